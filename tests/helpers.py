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


def sim_small_pipeline():
    """``(stages, stage_cfgs, pairing_cfg)`` of the composed ``data=sim_small`` config, as ``build_samples`` takes them."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from tcp import plugins
    from tcp.cli import conf_dir
    from tcp.experiment import STAGE_KINDS, build_stages

    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_small"])
    stage_cfgs = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in STAGE_KINDS}
    return build_stages(cfg), stage_cfgs, OmegaConf.to_container(cfg.pairing)


def service_unavailable(what: str, script: str, detail: str = "") -> None:
    """A test whose service (a SLURM cluster, a tracking server, a database) is not there: under ``CI=true``
    (``.ci/run`` starts every service) it fails, elsewhere it skips with a message naming the script that
    starts the service. Never returns."""
    import os

    import pytest

    message = f"{what} is not running: start it with {script}" + (f" ({detail})" if detail else "")
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"CI=true: {message}")
    pytest.skip(message)
