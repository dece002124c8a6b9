"""Gaussian-process regression: the implementation behind tcp's ``regressor`` and ``kernel`` stages.

Modules, from the bottom up:

* :mod:`tcp.gp.linalg` -- Cholesky factors, solves and inverses (LAPACK/BLAS through SciPy), jitter.
* :mod:`tcp.gp.kernels` -- :class:`~tcp.gp.kernels.ScaledKernel` and the built-in kernels (RBF, Matern,
  rational quadratic) with their config dataclasses.
* :mod:`tcp.gp.fitted` -- what the two regressors share once fitted (noise, hyperparameters, saved state).
* :mod:`tcp.gp.predictive` -- :class:`~tcp.gp.predictive.Prediction`, the target transform, the predictive
  distribution and the input checks every regressor shares (numpy only).
* :mod:`tcp.gp.lml` -- the exact log marginal likelihood with its analytic gradient (torch autograd
  functions; the isotropic kernels' blocked evaluation on fixed training distances, LAPACK in place).
* :mod:`tcp.gp.optimise` -- the optimiser's start (nearest-neighbour noise), L-BFGS-B in log variables and
  the report of how it ended (:func:`~tcp.gp.optimise.optimiser_status`).
* :mod:`tcp.gp.exact` -- :class:`~tcp.gp.exact.ExactGPRegressor` (the fit, the cached posterior, the saved
  state) and :class:`~tcp.gp.exact.ExactGPConfig`.
* :mod:`tcp.gp.incremental` -- :class:`~tcp.gp.incremental.IncrementalGP`: an exact GP's frozen
  hyperparameters, its posterior updated one sample (or block) at a time under a data budget.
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
