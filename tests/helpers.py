"""Helpers shared by several test modules (no fixtures here: those live in conftest.py)."""

import json

import numpy as np


def rewrite_model(src, dst, edit):
    """Copy a model.npz with its JSON document changed by ``edit(document)``."""
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    doc = json.loads(str(arrays["__meta__"][()]))
    edit(doc)
    arrays["__meta__"] = np.array(json.dumps(doc))
    with open(dst, "wb") as f:
        np.savez(f, **arrays)
    return dst
