"""Gaussian-process regression: the implementation behind tcp's ``regressor`` and ``kernel`` stages.

Modules, from the bottom up:

* :mod:`tcp.gp.linalg` -- Cholesky factors, solves and inverses (LAPACK/BLAS through SciPy), jitter.
* :mod:`tcp.gp.kernels` -- :class:`~tcp.gp.kernels.ScaledKernel` and the built-in kernels (RBF, Matern,
  rational quadratic) with their config dataclasses.
* :mod:`tcp.gp.fitted` -- what the two regressors share once fitted (noise, hyperparameters, saved state).
* :mod:`tcp.gp.predictive` -- :class:`~tcp.gp.predictive.Prediction`, the target transform, the predictive
  distribution and the input checks every regressor shares (numpy only).
* :mod:`tcp.gp.exact` -- :class:`~tcp.gp.exact.ExactGPRegressor` (exact LML, analytic gradient, cached
  posterior) and :class:`~tcp.gp.exact.ExactGPConfig`.
* :mod:`tcp.gp.svgp` -- :class:`~tcp.gp.svgp.SvgpRegressor` and :class:`~tcp.gp.svgp.SvgpConfig`.

The stage contract (:class:`tcp.stages.regressor.Regressor`) and the stages' registration
(:func:`tcp.stages.regressor.stage_specs`) stay in :mod:`tcp.stages.regressor`, which also re-exports the
names that used to live there. The configs' ``_target_`` name the classes here; the names they had before
(``tcp.stages.regressor.RbfKernel``, ...) are mapped by :data:`tcp.core.plugins.LEGACY_TARGETS`.

Layering: this package sits at the level of the stage kernels. It may import :mod:`tcp.core.errors` and
:mod:`tcp.core.plugins` (the registry: :func:`tcp.core.plugins.resolve_class` for a saved state's kernel class), and
nothing else of tcp: never :mod:`tcp.data`, :mod:`tcp.sim`, :mod:`tcp.model`, :mod:`tcp.online`,
:mod:`tcp.reporting`, :mod:`tcp.experiment` or :mod:`tcp.cli`. This file holds no code, so importing one
module (``tcp.gp.predictive``) does not import the others (torch, GPyTorch).
"""
