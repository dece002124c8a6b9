"""Regressors: texture features -> predicted cost with uncertainty (SPEC §7, eq. 3.18-3.27).

Contract (every ``regressor`` stage)
------------------------------------
::

    reg.fit(X, y)                  # X (n, d) float64 finite, y (n,) float64 finite; returns self
    pred = reg.predict(X_new)      # Prediction: mean, std_f (latent), std_y (with noise), each (m,)
    state = reg.get_state()        # dict of plain values / numpy arrays: enough to rebuild the posterior
    reg2 = type(reg).from_state(state)
    reg.info()                     # dict of scalars to log: hyperparameters, LML, max_cholesky_size, ...

Deterministic given its config (which carries the seed). Raises ``ValueError`` on non-finite input,
mismatched shapes, or fewer samples than it can fit. Inputs and targets are standardised on the
training set inside the regressor; predictions come back in target units.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Prediction:
    mean: np.ndarray
    std_f: np.ndarray
    std_y: np.ndarray


class Regressor(Protocol):
    def fit(self, X: np.ndarray, y: np.ndarray) -> "Regressor": ...

    def predict(self, X: np.ndarray) -> Prediction: ...

    def get_state(self) -> dict: ...

    def info(self) -> dict: ...


# ---- built-in stages below ----------------------------------------------------------------------
