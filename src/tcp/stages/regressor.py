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

This module holds the contract (:class:`Regressor`) and the registration of tcp's own ``regressor`` and
``kernel`` stages (:func:`stage_specs`, the ``tcp.stages`` entry point ``regressor``). The implementation
lives in :mod:`tcp.gp`; the names that used to be defined here are re-exported below, so that code and
plugins importing them from ``tcp.stages.regressor`` keep working (model files naming the old
``_target_`` are mapped by :data:`tcp.core.plugins.LEGACY_TARGETS`).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

# Compatibility names: these used to be defined in this module; the implementation lives in tcp.gp
# (kernels, linalg, predictive, optimise, exact, svgp). Importing them from here keeps working.
from tcp.gp.exact import ExactGPConfig, ExactGPRegressor
from tcp.gp.kernels import (
    Matern12Kernel,
    Matern12KernelConfig,
    Matern32Kernel,
    Matern32KernelConfig,
    Matern52Kernel,
    Matern52KernelConfig,
    MaternKernel,
    RationalQuadraticKernel,
    RationalQuadraticKernelConfig,
    RbfKernel,
    RbfKernelConfig,
    ScaledKernel,
)
from tcp.gp.linalg import JITTERS, cholesky_with_jitter
from tcp.gp.optimise import optimiser_status, projected_gradient_norm
from tcp.gp.predictive import TARGET_TRANSFORMS, Prediction, predictive_distribution, transform_target
from tcp.gp.svgp import SvgpConfig, SvgpRegressor
from tcp.core.plugins import registered_targets, resolve_class
from tcp.stages import StageSpec

__all__ = [
    "Regressor",
    "stage_specs",
    # compatibility names (tcp.gp)
    "ExactGPConfig",
    "ExactGPRegressor",
    "optimiser_status",
    "projected_gradient_norm",
    "MaternKernel",
    "Matern12Kernel",
    "Matern12KernelConfig",
    "Matern32Kernel",
    "Matern32KernelConfig",
    "Matern52Kernel",
    "Matern52KernelConfig",
    "RationalQuadraticKernel",
    "RationalQuadraticKernelConfig",
    "RbfKernel",
    "RbfKernelConfig",
    "ScaledKernel",
    "JITTERS",
    "cholesky_with_jitter",
    "TARGET_TRANSFORMS",
    "Prediction",
    "predictive_distribution",
    "transform_target",
    "SvgpConfig",
    "SvgpRegressor",
    "registered_targets",
    "resolve_class",
]


class Regressor(Protocol):
    """The contract of a ``regressor`` stage (the module docstring; checked at registration). ``predict``
    returns a :class:`~tcp.gp.predictive.Prediction`, whose optional parts (``q05``/``q95``, the target
    ``transform`` and ``z_mean``/``z_std``) are fields with defaults: a regressor without them leaves them
    ``None`` / ``"none"``."""

    def fit(self, X: np.ndarray, y: np.ndarray) -> "Regressor": ...

    def predict(self, X: np.ndarray) -> Prediction: ...

    def get_state(self) -> dict: ...

    @classmethod
    def from_state(cls, state: dict) -> "Regressor": ...

    def info(self) -> dict: ...


def stage_specs():
    return [
        StageSpec(
            "regressor",
            "exact_gp",
            ExactGPConfig,
            "exact GP (GPyTorch, float64, Cholesky), hyperparameters by maximum marginal likelihood",
        ),
        StageSpec(
            "regressor",
            "svgp",
            SvgpConfig,
            "sparse variational GP (GPyTorch, learned inducing points, minibatch NGD + Adam)",
        ),
        StageSpec("kernel", "rbf", RbfKernelConfig, "squared exponential with output scale (eq. 3.21)"),
        StageSpec("kernel", "matern12", Matern12KernelConfig, "Matern 1/2 (exponential) with output scale"),
        StageSpec("kernel", "matern32", Matern32KernelConfig, "Matern 3/2 with output scale"),
        StageSpec("kernel", "matern52", Matern52KernelConfig, "Matern 5/2 with output scale"),
        StageSpec("kernel", "rq", RationalQuadraticKernelConfig, "rational quadratic with output scale"),
    ]
