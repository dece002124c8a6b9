"""Texture descriptors: ROI patches -> feature vectors (SPEC §5: SFTA is the default).

Contract (every ``descriptor`` stage)
-------------------------------------
::

    stage.fit(patches, y)          # trainable stages only; fitted on the training split only
    X = stage.transform(patches)   # (N, h, w) uint8 -> (N, d) float64, finite
    stage.dim                      # d, known before transform is called
    stage.feature_names()          # d strings

Attributes ``trainable`` (bool) and ``colour`` (bool: wants (N, h, w, 3) RGB patches). ``transform`` is
deterministic, handles N = 0 (returns (0, d)) and raises ``ValueError`` naming the expected dtype/shape.
A stage may report deliberate departures (e.g. SFTA's empty border image) through ``stage.notes``, a
``collections.Counter`` of event names, which the run records.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Descriptor(Protocol):
    trainable: bool
    colour: bool
    dim: int

    def fit(self, patches: np.ndarray, y: np.ndarray) -> "Descriptor": ...

    def transform(self, patches: np.ndarray) -> np.ndarray: ...

    def feature_names(self) -> list[str]: ...


# ---- built-in stages below ----------------------------------------------------------------------
