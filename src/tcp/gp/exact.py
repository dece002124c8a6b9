"""The exact GP regressor (SPEC §7, thesis eq. 3.18-3.27): :class:`ExactGPRegressor` and its config.

The fit maximises the exact log marginal likelihood by L-BFGS-B with an analytic gradient
(:class:`_GaussianLML` on a GPyTorch kernel matrix, or :class:`_IsotropicLML` on fixed training
distances for an isotropic kernel with a formula); :func:`optimiser_status` reports how the optimiser
ended. The posterior is cached once (``alpha``, ``L^{-1}``, :mod:`tcp.gp.linalg`) and predictions are
triangular products. The stage contract is :class:`tcp.stages.regressor.Regressor`.
"""

from __future__ import annotations

import math
import time
import warnings
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from typing import Any

import gpytorch
import numpy as np
import torch

from tcp.gp.fitted import FittedGP
from tcp.gp.kernels import _DTYPE, RbfKernel, ScaledKernel, _built_kernel, check_kernel, _speed_mean, _speed_start, _sq_dist, _start_hypers
from tcp.gp.linalg import (
    _cholesky_in_place,
    _cholesky_solve_vector,
    _inverse_from_cholesky,
    _inverse_lower,
    _lower_times,
    _symmetric_from_triangle,
    cholesky_with_jitter,
)
from tcp.gp.predictive import (
    _PREDICT_CHUNK,
    TARGET_TRANSFORMS,
    Prediction,
    _check_X,
    _check_speed,
    _check_y,
    _feature_scale,
    _standardised_training_X,
    predictive_distribution,
    transform_target,
)
from tcp.core.plugins import resolve_class


class _GPModel(gpytorch.models.ExactGP):
    """Exact GP, zero-mean unless ``mean_module`` is given: the targets are standardised on the training
    set, so their mean is 0 by construction (and the thesis's eq. 3.26 is the zero-mean posterior); a
    ConstantMean would add a hyperparameter that the standardisation has already fixed. A speed-aware GP's
    mean is :class:`~tcp.gp.kernels.SpeedTrendMean` (a slope in the standardised speed)."""

    def __init__(self, train_x, train_y, likelihood, covar_module, mean_module=None):
        super().__init__(train_x, train_y, likelihood)
        self.mean_module = gpytorch.means.ZeroMean() if mean_module is None else mean_module
        self.covar_module = covar_module

    def forward(self, x):
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


class _GaussianLML(torch.autograd.Function):
    """Exact log marginal likelihood ``log N(y | 0, K + s I)`` by Cholesky, with the analytic gradient
    ``dL/dK = (alpha alpha^T - (K + s I)^{-1}) / 2`` (Rasmussen & Williams eq. 5.9),
    ``dL/ds = tr(dL/dK)`` and ``dL/dy = -alpha`` (``y`` is the targets less a fitted prior mean, where
    there is one).

    Autograd through ``torch.linalg.cholesky`` costs about ten Cholesky factorisations; this costs the
    factorisation and one inverse from the factor (LAPACK potri, :func:`~tcp.gp.linalg._inverse_from_cholesky`;
    measured 2x faster than two triangular solves against the identity at n = 2300). The kernel's own
    graph (O(n^2)) is left to autograd.
    """

    @staticmethod
    def forward(ctx, K, noise, y):
        Kn = K.clone()
        Kn.diagonal().add_(noise)
        L, info = torch.linalg.cholesky_ex(Kn)
        del Kn
        if int(info) != 0:
            ctx.failed = True
            return K.new_tensor(-math.inf)
        ctx.failed = False
        alpha = torch.cholesky_solve(y.unsqueeze(-1), L).squeeze(-1)
        n = y.shape[0]
        lml = -0.5 * torch.dot(y, alpha) - torch.log(torch.diagonal(L)).sum() - 0.5 * n * math.log(2 * math.pi)
        ctx.save_for_backward(L, alpha)
        return lml

    @staticmethod
    def backward(ctx, grad):
        if ctx.failed:
            raise RuntimeError("the training covariance is not positive definite at these hyperparameters")
        L, alpha = ctx.saved_tensors
        G = _symmetric_from_triangle(_inverse_from_cholesky(L))
        G.neg_()
        G.addr_(alpha, alpha)
        G.mul_(0.5 * grad)
        dy = alpha.mul(-grad) if ctx.needs_input_grad[2] else None
        return G, G.diagonal().sum(), dy


def _buffer(distances: dict, name: str) -> torch.Tensor:
    """An n x n float64 work buffer named ``name``, kept in the fit's ``distances`` dict (created on first
    use, the shape of ``distances["d2"]``)."""
    work = distances.setdefault("work", {})
    if name not in work:
        work[name] = torch.empty_like(distances["d2"])
    return work[name]


_BLOCK_ELEMENTS = 1 << 16
"""About this many matrix entries per row block of :func:`_row_blocks` (512 KiB of float64): a block's
temporaries stay in the CPU's cache, so the kernel formula's several elementwise steps cost one pass
over the n x n matrices, not one pass each."""


def _row_blocks(n: int, elements: int | None = None) -> list[tuple[int, int]]:
    """Row ranges ``[a, b)`` covering ``0 .. n``, each block's trapezoid of the lower triangle (rows
    ``a..b-1``, columns ``0..b-1``) about ``elements`` entries (default :data:`_BLOCK_ELEMENTS`), at
    least 8 rows."""
    elements = _BLOCK_ELEMENTS if elements is None else int(elements)
    blocks, a = [], 0
    while a < n:
        b = int((a + math.sqrt(a * a + 4.0 * elements)) / 2)  # (b - a) b = elements
        b = min(n, max(b, a + 8))
        blocks.append((a, b))
        a = b
    return blocks


@contextmanager
def _one_torch_thread():
    """torch's intra-op threads at 1 inside the block, restored after.

    The fit's block passes are some 200 small torch operations per evaluation, each of which torch would
    split across its OpenMP threads: every split waits for its slowest thread, and on a machine with two
    cores that thread shares a core with OpenBLAS's worker, which spins for a while after each LAPACK call,
    or with another process. Measured on the shared 2-core EPYC at n = 1,500: an evaluation took 1.0-1.1x
    the LAPACK floor with one torch thread and two BLAS threads, 2.2-17x with two of each (the blocks are
    cache-resident, so one thread loses little)."""
    threads = torch.get_num_threads()
    if threads != 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if threads != 1:
            torch.set_num_threads(threads)


def _kernel_block(kernel, distances, a, b, ell, sh):
    """``r2``, ``r`` (or None) and ``rho = formula(r2, r)`` of the rows ``a..b-1``, columns ``0..b-1`` of the
    training distances at length scale ``ell``: fresh, contiguous ``(b - a, b)`` tensors."""
    r2 = torch.mul(distances["d2"][a:b, :b], 1.0 / (ell * ell))
    r = torch.mul(distances["d"][a:b, :b], 1.0 / ell) if kernel.uses_r else None
    return r2, r, kernel.formula(r2, r, **sh)


class _IsotropicLML(torch.autograd.Function):
    """Exact LML of an isotropic kernel whose matrix is ``sigma^2 rho(d / lambda) + sigma_n^2 I`` for
    fixed training distances ``d`` (:meth:`~tcp.gp.kernels.ScaledKernel.train_distances`), with the analytic gradient
    in ``sigma^2``, ``lambda``, ``sigma_n^2`` and the shape parameters:
    ``dL/dtheta = sum(W * dK/dtheta) / 2`` with ``W = alpha alpha^T - K^{-1}`` (R&W eq. 5.9); ``dK/dtheta``
    comes from the kernel's :meth:`~tcp.gp.kernels.ScaledKernel.formula_grad`. Replaces GPyTorch
    recomputing the distances and autograd through the kernel graph at every L-BFGS evaluation.
    Inputs after ``y`` are 0-d tensors; ``shape_names`` names the trailing ones.

    Only lower triangles are ever formed, in two n x n buffers kept across the fit's evaluations (each
    backward runs before the next forward): the forward writes ``K``'s lower triangle block by block
    (:func:`_row_blocks`, each block's temporaries in cache) and ``rho``'s beside it, LAPACK ``potrf``
    factors ``K`` in place without touching its upper triangle, and the backward turns the factor into
    ``K^{-1}``'s lower triangle in place (``potri``). The output scale's gradient then needs no pass
    (``sum(W * rho)`` from ``y.alpha``, ``alpha.alpha`` and ``tr(K^{-1})``, see :meth:`backward`); the
    others take one pass over the blocks of ``K^{-1}``, ``rho`` and the distances. The LAPACK calls are the
    floor of an evaluation; ``benchmarks/bench_gp.py`` measures the rest against it.
    """

    @staticmethod
    def forward(ctx, kernel, distances, y, shape_names, outputscale, lengthscale, noise, *shape):
        s, ell, sn = float(outputscale), float(lengthscale), float(noise)
        sh = {k: float(v) for k, v in zip(shape_names, shape)}
        n = y.shape[0]
        K, R = _buffer(distances, "K"), _buffer(distances, "rho")
        blocks = _row_blocks(n)
        with _one_torch_thread():
            for a, b in blocks:  # rows a..b-1, columns 0..b-1: the lower triangle and the diagonal squares
                _, _, rho = _kernel_block(kernel, distances, a, b, ell, sh)
                torch.mul(rho, s, out=K[a:b, :b])
                R[a:b, :b].copy_(rho)  # kept for the backward: potrf overwrites K
        K.diagonal().add_(sn)
        L, ok = _cholesky_in_place(K, clean=False)  # lower triangle only; the upper keeps K's values
        ctx.meta = (kernel, distances, shape_names, s, ell, sn, sh, blocks)
        if not ok:
            ctx.failed = True
            return y.new_tensor(-math.inf)
        ctx.failed = False
        alpha = _cholesky_solve_vector(L, y)
        y_alpha = torch.dot(y, alpha)
        lml = -0.5 * y_alpha - torch.log(torch.diagonal(L)).sum() - 0.5 * n * math.log(2 * math.pi)
        ctx.save_for_backward(L, alpha, y_alpha)
        return lml

    @staticmethod
    def backward(ctx, grad):
        if ctx.failed:
            raise RuntimeError("the training covariance is not positive definite at these hyperparameters")
        kernel, distances, shape_names, s, ell, sn, sh, blocks = ctx.meta
        L, alpha, y_alpha = ctx.saved_tensors
        n = alpha.shape[0]
        T = L.detach()
        _inverse_from_cholesky(T, overwrite=True)  # T's lower triangle is now K^{-1}'s
        alpha_alpha, trace = torch.dot(alpha, alpha), torch.diagonal(T).sum()
        g_noise = 0.5 * (alpha_alpha - trace)
        # sum(W * rho) without a pass: K = s rho + sn I, K alpha = y and tr(K^{-1} K) = n give
        # alpha^T rho alpha = (y.alpha - sn alpha.alpha) / s and tr(K^{-1} rho) = (n - sn tr(K^{-1})) / s
        g_s = 0.5 * (y_alpha - sn * alpha_alpha - n + sn * trace) / s
        names = ["log_lengthscale", *shape_names]
        sums = torch.zeros(len(names), dtype=T.dtype)  # sum(W * d rho / d name), ...
        R = distances["work"]["rho"]
        with _one_torch_thread():
            for a, b in blocks:
                r2 = torch.mul(distances["d2"][a:b, :b], 1.0 / (ell * ell))
                r = torch.mul(distances["d"][a:b, :b], 1.0 / ell) if kernel.uses_r else None
                d_rho = kernel.formula_grad(r2, r, R[a:b, :b], **sh)
                # 2 (alpha alpha^T - K^{-1}): each entry below the diagonal stands for its mirror too
                W = torch.addr(T[a:b, :b], alpha[a:b], alpha[:b], beta=-2.0, alpha=2.0)
                square = W[:, a:]  # the diagonal square: its strict upper triangle is not K^{-1}'s
                diag = square.diagonal().mul(0.5)
                square.tril_(-1)
                square.diagonal().copy_(diag)
                w = W.reshape(-1)
                for i, k in enumerate(names):
                    sums[i] += torch.dot(w, d_rho[k].reshape(-1))
        g_ell = 0.5 * s * sums[0] / ell
        g_shape = [grad * 0.5 * s * sums[1 + i] for i in range(len(shape_names))]
        return (None, None, None, None, grad * g_s, grad * g_ell, grad * g_noise, *g_shape)


def projected_gradient_norm(x, g, bounds=None) -> float:
    """Infinity norm of the projected gradient, the quantity L-BFGS-B compares with its ``pgtol``.

    A component whose variable sits at a bound and whose descent direction leaves the box is clipped
    to the distance to that bound (Byrd, Lu, Nocedal & Zhu 1995; ``projgr`` of the Fortran code): with
    no bound active the projected gradient is the gradient.

    Parameters
    ----------
    x, g : (p,) array_like of float
        The point and the gradient of the minimised function there.
    bounds : sequence of (low, high), optional
        Per variable; ``None`` (or an infinite value) for an open side.

    Returns
    -------
    float
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    pg = np.asarray(g, dtype=np.float64).reshape(-1).copy()
    if x.shape != pg.shape:
        raise ValueError(f"x and g must have the same length, got {x.shape[0]} and {pg.shape[0]}")
    if bounds is not None:
        for i, (low, high) in enumerate(bounds):
            if pg[i] < 0 and high is not None and np.isfinite(high):
                pg[i] = max(x[i] - high, pg[i])
            elif pg[i] > 0 and low is not None and np.isfinite(low):
                pg[i] = min(x[i] - low, pg[i])
    return float(np.abs(pg).max()) if pg.size else 0.0


def optimiser_status(res, pgtol: float, bounds=None) -> dict:
    """What a SciPy L-BFGS-B result says about its end, as scalars to log.

    L-BFGS-B often stops with ``ABNORMAL_TERMINATION_IN_LNSRCH`` at the optimum itself (the line search
    cannot improve on a point whose gradient is at rounding level), so ``converged`` is ``success`` *or*
    a projected gradient within ``pgtol``; an iteration or evaluation limit, or a failed line search away
    from a stationary point, gives ``converged=False``.

    Returns
    -------
    dict
        converged (bool), optimizer_success (bool), optimizer_status (int, SciPy's code),
        optimizer_message (str), projected_gradient (float, infinity norm, at ``res.x``), pgtol (float).
    """
    message = res.message.decode() if isinstance(res.message, bytes) else str(res.message)
    jac = getattr(res, "jac", None)
    pg = projected_gradient_norm(res.x, jac, bounds) if jac is not None else float("nan")
    success = bool(res.success)
    return {"converged": bool(success or pg <= pgtol), "optimizer_success": success,
            "optimizer_status": int(res.status), "optimizer_message": message,
            "projected_gradient": pg, "pgtol": float(pgtol)}


def _kernel_forward(covar_module, x1, x2=None, diag=False):
    """Dense ``k(x1, x2)`` (or its diagonal) straight from the GPyTorch kernel's ``forward``, bypassing the
    lazy ``__call__`` machinery (about 0.4 ms per call at one test point)."""
    out = covar_module.forward(x1, x1 if x2 is None else x2, diag=diag)
    return out.to_dense() if hasattr(out, "to_dense") else out


def _softplus_positive(constraint) -> bool:
    """Whether a GPyTorch constraint maps its raw parameter to ``softplus(raw) + lower`` with no upper bound
    (``Positive``, ``GreaterThan``: every hyperparameter of tcp's kernels and likelihood)."""
    return (isinstance(constraint, gpytorch.constraints.GreaterThan) and constraint.enforced
            and not math.isfinite(float(constraint.upper_bound))
            and isinstance(constraint._transform, torch.nn.Softplus) and float(constraint._transform.beta) == 1.0)


def _log_from_raw(raw: np.ndarray, logs: np.ndarray) -> np.ndarray:
    """The optimiser's variables: ``log(softplus(raw))`` (the log of the hyperparameter above its lower
    bound) where ``logs``, the raw parameter elsewhere."""
    return np.where(logs, np.log(np.logaddexp(0.0, raw)), raw)


def _raw_from_log(x: np.ndarray, logs: np.ndarray) -> np.ndarray:
    """Inverse of :func:`_log_from_raw`: ``raw = softplus^{-1}(exp(x))``, ``softplus^{-1}(v) = v + log(-expm1(-v))``."""
    v = np.exp(np.where(logs, x, 0.0))
    return np.where(logs, v + np.log(-np.expm1(-v)), x)


def _log_gradient(raw: np.ndarray, grad_raw: np.ndarray, logs: np.ndarray) -> np.ndarray:
    """The gradient in the variables of :func:`_log_from_raw` from the gradient in the raw parameters:
    ``d/dx = d/draw * softplus(raw) / sigmoid(raw)`` (-> 1 x ``d/draw`` as ``raw -> -inf``)."""
    r = np.where(logs, raw, 0.0)
    u = np.exp(-np.abs(r))
    softplus = np.maximum(r, 0.0) + np.log1p(u)
    sigmoid = np.where(r >= 0, 1.0 / (1.0 + u), u / (1.0 + u))
    factor = np.divide(softplus, sigmoid, out=np.ones_like(r), where=sigmoid > 0)
    return np.where(logs, grad_raw * factor, grad_raw)


def _nearest_neighbour_noise(Xs: torch.Tensor, ys: torch.Tensor, seed: int, m: int = 1000) -> float:
    """Half the mean squared difference between a target and its nearest neighbour's, over ``min(m, n)``
    rows drawn (seeded) without replacement, each against all ``n`` rows (itself excluded; Euclidean, in the
    standardised inputs): the noise variance if the latent function were constant over the neighbour
    distance (a difference-based noise estimate; it errs high where the neighbours are far).

    Parameters
    ----------
    Xs : (n, d) torch.Tensor, float64
        Standardised inputs, n >= 2.
    ys : (n,) torch.Tensor, float64
        Standardised targets.
    seed : int
    m : int

    Returns
    -------
    float
        In the standardised target's units (variance 1).
    """
    n = Xs.shape[0]
    rows = np.sort(np.random.default_rng(seed).choice(n, size=min(int(m), n), replace=False))
    diffs = []
    for i in range(0, len(rows), 256):  # (256, n) distances at a time
        r = torch.as_tensor(rows[i:i + 256])
        d = torch.cdist(Xs[r], Xs)
        d[torch.arange(len(r)), r] = math.inf
        diffs.append(ys[r] - ys[d.argmin(1)])
    return float(0.5 * torch.cat(diffs).square().mean())


_NOISE_START = (0.01, 0.9)
"""The start's noise variance (standardised target) is :func:`_nearest_neighbour_noise` clipped to this range."""


class ExactGPRegressor(FittedGP):
    """Exact Gaussian-process regression (SPEC §7, thesis eq. 3.18-3.27), GPyTorch, float64.

    Inputs are standardised per feature and the target is standardised, both on the training set. The
    hyperparameters ``theta = (sigma^2, lambda, sigma_n^2)`` (output scale, length scale(s), noise)
    maximise the exact log marginal likelihood (SciPy's L-BFGS-B in their logs), computed
    by Cholesky with an analytic gradient. The GPyTorch ``ExactGP`` defines the model (its ``covar_module``
    computes every kernel matrix); after fitting (and after :meth:`from_state`) the posterior is cached
    once, as ``alpha = K^{-1} y`` and ``L^{-1}`` (``K = L L^T``, noise included), so a prediction is
    ``mean = k_*^T alpha`` and ``var_f = k(x_*, x_*) - |L^{-1} k_*|^2`` -- the exact Cholesky posterior,
    equal to GPyTorch's under ``max_cholesky_size`` and ``fast_pred_var(False)`` (tested), without
    GPyTorch refactorising the training covariance on each call.

    Parameters
    ----------
    kernel : ScaledKernel, optional
        Covariance (Hydra group ``regressor/kernel``); ``None`` means ``RbfKernel()``.
    max_cholesky_size : int
        Passed to GPyTorch; fitting more samples than this raises ``ValueError`` instead of silently
        switching to an iterative solver.
    optimizer : {"lbfgs"}
    max_iter : int
        L-BFGS iterations per start.
    restarts : int
        Extra starts from random hyperparameters (drawn with ``seed``); the best LML wins.
    seed : int
    min_noise : float
        Lower bound on the noise variance of the *standardised* target.
    min_samples : int
        Fewer training samples raise ``ValueError``.
    target_transform : {"none", "log"}
        ``"log"`` fits the GP to ``log(y)`` (every ``y`` must be > 0) and predicts the log-normal
        distribution of ``y``: no predicted mean or quantile is negative.
    speed_input : bool
        ``X``'s last column is the window speed in m/s (raw, > 0): the kernel is then
        :class:`~tcp.gp.kernels.SpeedProductKernel` over the configured kernel on the other columns, with
        its own speed length scale, flat in speed past the training speeds, and the prior mean is a
        slope in speed, at least :data:`~tcp.gp.kernels.SLOPE_FLOOR` (``info()``: ``speed_lengthscale``,
        ``speed_slope``). Fitted through GPyTorch's kernel matrix and autograd
        (:class:`_GaussianLML`), not the isotropic fast path; predictions through GPyTorch too.

    Notes
    -----
    A constant target (zero standard deviation) raises ``ValueError``: the marginal likelihood of a
    constant is unbounded (sigma^2 -> 0, sigma_n^2 -> min_noise), so any fitted GP would be arbitrary.
    A constant *feature* (up to rounding, :func:`~tcp.gp.predictive._feature_scale`) is left at 0 after
    standardisation (its std is taken as 1) and has no effect.
    A training covariance that does not factor at the fitted hyperparameters (duplicated inputs with a
    near-zero noise) gets a jitter on its diagonal, escalated through :data:`~tcp.gp.linalg.JITTERS` times its mean
    diagonal; ``info()`` records ``jitter`` (absolute, standardised units) and ``jitter_escalations``.
    """

    OPTIMIZERS = ("lbfgs",)
    _LOG_SPACE = True
    """L-BFGS-B's variables are the logs of the positive hyperparameters (above their lower bounds), as
    scikit-learn's are; ``False``: GPyTorch's raw parameters, as tcp's fit before issue 16
    (``benchmarks/gp_start.py`` compares the two)."""
    PGTOL = 1e-6
    """L-BFGS-B's tolerance on the projected gradient (infinity norm) of ``-LML / n`` in its variables."""
    FTOL = 1e-10
    """L-BFGS-B's tolerance on the relative change of ``-LML / n``."""

    def __init__(
        self,
        kernel: Any = None,
        max_cholesky_size: int = 100000,
        optimizer: str = "lbfgs",
        max_iter: int = 200,
        restarts: int = 0,
        seed: int = 0,
        min_noise: float = 1e-6,
        min_samples: int = 3,
        target_transform: str = "none",
        speed_input: bool = False,
    ):
        if kernel is None:
            kernel = RbfKernel()
        check_kernel(kernel)
        if optimizer not in self.OPTIMIZERS:
            raise ValueError(f"optimizer {optimizer!r} is unknown; allowed: {list(self.OPTIMIZERS)}")
        if target_transform not in TARGET_TRANSFORMS:
            raise ValueError(f"target_transform {target_transform!r} is unknown; allowed: {list(TARGET_TRANSFORMS)}")
        for key, value, low in (("max_cholesky_size", max_cholesky_size, 1), ("max_iter", max_iter, 1),
                                ("restarts", restarts, 0), ("min_samples", min_samples, 1)):
            if int(value) < low:
                raise ValueError(f"{key} must be >= {low}, got {value}")
        if not float(min_noise) > 0:
            raise ValueError(f"min_noise must be > 0, got {min_noise}")
        self.kernel = kernel
        self.max_cholesky_size = int(max_cholesky_size)
        self.optimizer = optimizer
        self.max_iter = int(max_iter)
        self.restarts = int(restarts)
        self.seed = int(seed)
        self.min_noise = float(min_noise)
        self.min_samples = int(min_samples)
        self.target_transform = str(target_transform)
        self.speed_input = bool(speed_input)
        self._model = None
        self._info = {}
        self._trace = []  # (time.perf_counter(), lml) of every evaluation of the last fit's optimiser

    # -- configuration ------------------------------------------------------------------------------

    def _config(self):
        return {"max_cholesky_size": self.max_cholesky_size, "optimizer": self.optimizer,
                "max_iter": self.max_iter, "restarts": self.restarts, "seed": self.seed,
                "min_noise": self.min_noise, "min_samples": self.min_samples,
                "target_transform": self.target_transform, "speed_input": self.speed_input}

    def _settings(self):
        stack = ExitStack()
        stack.enter_context(gpytorch.settings.max_cholesky_size(self.max_cholesky_size))
        stack.enter_context(gpytorch.settings.fast_pred_var(False))
        stack.enter_context(gpytorch.settings.skip_posterior_variances(False))
        # pinned: a factorisation that fails retries with this jitter on the diagonal (x10 per try)
        stack.enter_context(gpytorch.settings.cholesky_jitter(double_value=1e-8))
        return stack

    def _build(self, Xs, ys):
        likelihood = gpytorch.likelihoods.GaussianLikelihood(
            noise_constraint=gpytorch.constraints.GreaterThan(self.min_noise)
        ).to(_DTYPE)
        covar = _built_kernel(self.kernel, Xs.shape[1], self.speed_input, Xs[:, -1])
        model = _GPModel(Xs, ys, likelihood, covar, _speed_mean(self.speed_input)).to(_DTYPE)
        return model, likelihood

    # -- fitting ------------------------------------------------------------------------------------

    def fit(self, X, y):
        """Standardise, maximise the exact LML, and cache the posterior. Returns ``self``.

        Parameters
        ----------
        X : (n, d) array_like of float
        y : (n,) array_like of float
            With ``target_transform="log"``, every value must be > 0.
        """
        t0 = time.perf_counter()
        X = _check_X(X)
        y = _check_y(y, X.shape[0])
        n, d = X.shape
        if n < self.min_samples:
            raise ValueError(f"exact GP needs at least min_samples={self.min_samples} training samples, got {n}")
        if n > self.max_cholesky_size:
            raise ValueError(
                f"{n} training samples exceed max_cholesky_size={self.max_cholesky_size}: GPyTorch would leave "
                f"the exact Cholesky solve; raise regressor.max_cholesky_size to at least {n}"
            )
        z = transform_target(y, self.target_transform)
        z_std = float(z.std())
        if not z_std > 1e-12 * max(1.0, abs(float(z.mean()))):
            raise ValueError(f"y is constant (all {n} values = {y[0]!r}); a GP cannot be fitted to a constant target")
        _check_speed(X, self.speed_input)
        self._x_mean, self._x_std = _feature_scale(X, self.speed_input)
        self._y_mean, self._y_std = float(z.mean()), z_std
        self._X, self._y = X.copy(), y.copy()
        Xs, ys = self._standardised()
        model, likelihood = self._build(Xs, ys)

        self._trace = []
        starts = [self._start(Xs, ys, model, likelihood)]
        gen = torch.Generator().manual_seed(self.seed)
        for _ in range(self.restarts):
            starts.append({**starts[0], **self._random_start(d - self.speed_input, gen)})
        best = None
        iterations = evaluations = 0
        for start in starts:
            self._set_hypers(model, likelihood, start)
            lml, its, evals, status = self._optimise(model, likelihood, Xs, ys, trace=self._trace)
            iterations += its
            evaluations += evals
            if math.isfinite(lml) and (best is None or lml > best[0]):
                best = (lml, {k: v.detach().clone() for k, v in model.state_dict().items()}, status)
        if best is None:
            raise RuntimeError("exact GP: the marginal likelihood was not finite at any start")
        model.load_state_dict(best[1])
        self._model, self._likelihood = model, likelihood
        self._model.eval()
        self._likelihood.eval()
        t_opt = time.perf_counter() - t0
        cache = self._cache_posterior(Xs, ys)
        self._info = self._hyper_info()
        self._info.update(lml=float(best[0]), n_train=n, n_features=d, max_cholesky_size=self.max_cholesky_size,
                          iterations=iterations, evaluations=evaluations, optimise_seconds=t_opt,
                          fit_seconds=time.perf_counter() - t0,
                          target_transform=self.target_transform, **best[2], **cache)
        return self

    def _standardised(self):
        Xs = _standardised_training_X(self._X, self._x_mean, self._x_std, self.speed_input)
        Xs = torch.as_tensor(Xs, dtype=_DTYPE)
        z = transform_target(self._y, self.target_transform)
        ys = torch.as_tensor((z - self._y_mean) / self._y_std, dtype=_DTYPE)
        return Xs, ys

    def _start(self, Xs, ys, model, likelihood) -> dict:
        """The first start of the optimiser, from the standardised training data: output scale 1 and length
        scale sqrt(d) (:meth:`_default_start`), the noise variance from the targets' nearest-neighbour
        differences (:func:`_nearest_neighbour_noise`, clipped to :data:`_NOISE_START`).

        Chosen in ``benchmarks/gp_start.py`` (seeds 100-104; the README's table is on other seeds): of the
        candidates, the noise estimate is what saved evaluations (the step family with heavy-tailed noise:
        12-13 to reach within 0.01 of the best LML, against 23 from a noise of 0.1); a length scale from
        the median pairwise distance saved none, and a start from a fit on a 256-row subsample once found a
        local optimum 33 nats below the best.

        With :attr:`speed_input` the length scale is sqrt(d - 1) (the texture columns) and the speed
        hyperparameters start from :func:`~tcp.gp.kernels._speed_start` (the length scale from the
        standardised speed range, the mean's slope from a straight line in speed); random restarts keep
        these speed starts."""
        start = self._default_start(Xs.shape[1] - self.speed_input)
        if self.speed_input:
            start.update(_speed_start(Xs, ys))
        if Xs.shape[0] >= 2:
            low, high = _NOISE_START
            start["noise"] = min(max(_nearest_neighbour_noise(Xs, ys, self.seed), low), high)
        return start

    @staticmethod
    def _default_start(d):
        # standardised inputs: E|x - x'|^2 = 2 d, so lambda = sqrt(d) puts typical pairs at k ~ exp(-1)
        return {"outputscale": 1.0, "lengthscale": math.sqrt(d), "noise": 0.1}

    @staticmethod
    def _random_start(d, gen):
        u = torch.rand(3, generator=gen, dtype=_DTYPE).tolist()
        return {"outputscale": 10 ** (2 * u[0] - 1), "lengthscale": math.sqrt(d) * 10 ** (2 * u[1] - 1.3),
                "noise": 10 ** (-3 * u[2])}

    def _set_hypers(self, model, likelihood, start):
        _start_hypers(model.covar_module, start["outputscale"], start["lengthscale"], start.get("speed_lengthscale"))
        if "slope" in start:
            model.mean_module.slope = start["slope"]
        likelihood.noise = max(start["noise"], 10 * self.min_noise)

    def _lml(self, model, likelihood, Xs, ys, distances=None):
        """Exact LML at the model's hyperparameters, differentiable in them. With ``distances`` (from
        :meth:`~tcp.gp.kernels.ScaledKernel.train_distances`: an isotropic kernel with a ``formula`` and its
        ``formula_grad``) through :class:`_IsotropicLML`, else GPyTorch builds the kernel matrix and
        :class:`_GaussianLML` differentiates the LML in it (the two agree to 1e-9, tested)."""
        noise = likelihood.noise.reshape(())
        if distances is not None:
            ck = model.covar_module
            shape = self.kernel.shape_params(ck.base_kernel)
            return _IsotropicLML.apply(self.kernel, distances, ys, tuple(shape), ck.outputscale.reshape(()),
                                       ck.base_kernel.lengthscale.reshape(()), noise, *shape.values())
        with self._settings():
            K = model.covar_module(Xs).to_dense()
        if self.speed_input:  # the prior mean a u (tcp.gp.kernels.SpeedTrendMean): the LML of the residual
            ys = ys - model.mean_module(Xs)
        return _GaussianLML.apply(K, noise, ys)

    def _optimise(self, model, likelihood, Xs, ys, trace=None):
        """Maximise the LML from the model's current hyperparameters by L-BFGS-B (SciPy, the optimiser
        scikit-learn uses) on ``-LML / n``, in the logs of the hyperparameters (:attr:`_LOG_SPACE`;
        unconstrained: GPyTorch's constraints keep each above its lower bound), to :attr:`PGTOL` and
        :attr:`FTOL`. Returns ``(lml, iterations, evaluations, status)``, ``status`` from
        :func:`optimiser_status`. A list ``trace`` gets ``(time.perf_counter(), lml)`` at the end of every
        evaluation (value and gradient): the optimiser's trajectory, for benchmarks.

        In log variables a length scale of 4 and a noise of 0.01 move alike; in the raw (softplus-inverse)
        parameters the first moves linearly, the second logarithmically, which cost L-BFGS-B evaluations
        (``benchmarks/gp_start.py``).

        ``torch.optim.LBFGS`` converged in as many iterations, but constructing any torch optimiser
        imports ``torch._dynamo`` (2.2 s, measured) — more than a whole fit of the smaller class."""
        from scipy.optimize import minimize  # deferred: scipy is heavy to import

        model.train()
        likelihood.train()
        named = [(p, c) for _, p, c in model.named_parameters_and_constraints() if p.requires_grad]
        params = [p for p, _ in named]
        sizes = [p.numel() for p in params]
        logs = np.concatenate([np.full(p.numel(), self._LOG_SPACE and _softplus_positive(c)) for p, c in named])
        n = ys.shape[0]
        fast = isinstance(self.kernel, ScaledKernel) and not self.speed_input  # tcp's own kernels' analytic fit
        distances = self.kernel.train_distances(Xs) if fast else None
        last = {}  # the LML at the last evaluated point, so the optimum's is not computed twice

        def assign(x):
            raw = _raw_from_log(x, logs)
            with torch.no_grad():
                for p, chunk in zip(params, np.split(raw, np.cumsum(sizes)[:-1])):
                    p.copy_(torch.from_numpy(chunk).reshape(p.shape))
            return raw

        def loss_and_grad(x):
            raw = assign(x)
            for p in params:
                p.grad = None
            lml = self._lml(model, likelihood, Xs, ys, distances)
            last.update(x=x.copy(), lml=float(lml.detach()))
            if not torch.isfinite(lml):
                # outside the positive-definite region: a huge loss, so the line search backs off
                if trace is not None:
                    trace.append((time.perf_counter(), -math.inf))
                return 1e10, np.zeros_like(x)
            loss = -lml / n
            loss.backward()
            grad = torch.cat([p.grad.reshape(-1) for p in params]).numpy().astype(np.float64)
            if trace is not None:
                trace.append((time.perf_counter(), last["lml"]))
            return float(loss.detach()), _log_gradient(raw, grad, logs)

        raw0 = torch.cat([p.detach().reshape(-1) for p in params]).numpy().astype(np.float64)
        x0 = _log_from_raw(raw0, logs)
        res = minimize(loss_and_grad, x0, jac=True, method="L-BFGS-B",
                       options={"maxiter": self.max_iter, "maxfun": 2 * self.max_iter, "gtol": self.PGTOL,
                                "ftol": self.FTOL, "maxcor": 20})
        x = np.asarray(res.x, dtype=np.float64)
        assign(x)
        if "x" in last and np.array_equal(last["x"], x):
            lml = last["lml"]
        else:
            with torch.no_grad():
                lml = float(self._lml(model, likelihood, Xs, ys, distances))
        return lml, int(res.nit), int(res.nfev), optimiser_status(res, self.PGTOL)

    @torch.no_grad()
    def _cache_posterior(self, Xs, ys) -> dict:
        """Factor the training covariance once (jitter escalation if needed) and keep ``alpha``, ``L^{-1}``."""
        with self._settings():
            K = _kernel_forward(self._model.covar_module, Xs)
        K.diagonal().add_(self._noise())
        L, jitter, escalations = cholesky_with_jitter(K)
        del K
        self._slope = float(self._model.mean_module.slope.detach().reshape(())) if self.speed_input else 0.0
        resid = ys - self._slope * Xs[:, -1] if self.speed_input else ys
        self._alpha = torch.cholesky_solve(resid.unsqueeze(-1), L).squeeze(-1).numpy()
        # L^{-1} once (LAPACK trtri, in place on the Fortran-ordered factor; the upper triangle is never
        # read): a prediction is then a triangular *product*, which a threaded BLAS splits across cores,
        # where the triangular solve it replaces is sequential
        self._Linv = _inverse_lower(L.numpy())
        self._Xs = Xs
        self._jitter = float(jitter)
        # the fitted hyperparameters as numpy values, for the prediction path (no GPyTorch call there)
        ck = self._model.covar_module
        self._noise_value = self._noise()
        self._outputscale = float(ck.outputscale.detach())
        has_ell = getattr(ck.base_kernel, "has_lengthscale", False) and not self.speed_input
        fast = isinstance(self.kernel, ScaledKernel) and has_ell  # the numpy prediction path of tcp's own kernels
        self._profile_np = self.kernel.numpy_profile(ck.base_kernel) if fast else None
        if self._profile_np is not None:
            self._ell = ck.base_kernel.lengthscale.detach().numpy().reshape(-1).copy()
            self._A = Xs.numpy() / self._ell  # training inputs in length-scale units
            self._A_sq = (self._A * self._A).sum(1)
        return {"jitter": float(jitter), "jitter_escalations": int(escalations)}

    # -- prediction ---------------------------------------------------------------------------------

    def _standardise_X(self, X) -> np.ndarray:
        X = _check_X(X)
        if X.shape[1] != self._X.shape[1]:
            raise ValueError(f"X has {X.shape[1]} features, the regressor was fitted on {self._X.shape[1]}")
        return (_check_speed(X, self.speed_input) - self._x_mean) / self._x_std

    def latent(self, X):
        """Posterior mean and variance of the latent ``f`` from the cached posterior, in *standardised*
        units of the fitted target (``(z - y_mean) / y_std``, ``z = y`` or ``log y``).

        ``mean = m(x_*) + k_*^T alpha``, ``var_f = k(x_*, x_*) - |L^{-1} k_*|^2`` with ``L^{-1}`` computed
        once at fit time (``m = 0``, or ``a u`` with :attr:`speed_input`). The product ``L^{-1} k_*`` reads
        the whole triangle, so its cost is memory traffic (21 MB at n = 2300): a few test points go through BLAS ``trmv`` one at a time, which a threaded
        BLAS runs on every core (a triangular solve, ``trsv``, cannot be split that way); more go
        through ``trmm`` in chunks of ``_PREDICT_CHUNK``. Kernels with a numpy ``profile`` build
        ``k_*`` in numpy (a GPyTorch call costs more than that arithmetic), others through GPyTorch.

        Returns
        -------
        mean, var_f : (m,) ndarray of float64
        """
        self._require_fitted()
        Xs = self._standardise_X(X)
        m = Xs.shape[0]
        mean = np.empty(m)
        var_f = np.empty(m)
        for i in range(0, m, _PREDICT_CHUNK):
            xc = Xs[i:i + _PREDICT_CHUNK]
            Ks, prior = self._cross(xc)  # (mc, n), (mc,)
            mean[i:i + xc.shape[0]] = Ks @ self._alpha
            if self.speed_input:
                mean[i:i + xc.shape[0]] += self._slope * xc[:, -1]
            V = _lower_times(self._Linv, Ks)  # (n, mc)
            var_f[i:i + xc.shape[0]] = prior - np.einsum("ij,ij->j", V, V)
        return mean, var_f

    def _cross(self, xs: np.ndarray):
        """``k(x_*, X_train)`` (m, n) and the prior variances ``k(x_*, x_*)`` (m,) for standardised
        test inputs: numpy where the kernel has a numpy form, else GPyTorch."""
        if self._profile_np is not None:
            b = xs / self._ell
            Ks = self._outputscale * self._profile_np(_sq_dist(b, self._A, self._A_sq))
            return Ks, np.full(xs.shape[0], self._outputscale)  # stationary: k(x, x) = sigma^2
        ck = self._model.covar_module
        xt = torch.as_tensor(xs, dtype=_DTYPE)
        with torch.no_grad():
            return _kernel_forward(ck, xt, self._Xs).numpy(), _kernel_forward(ck, xt, diag=True).numpy()

    @torch.no_grad()
    def latent_gpytorch(self, X):
        """As :meth:`latent`, through GPyTorch's own exact predictive distribution (it refactorises the
        training covariance per call: slow; kept as the reference the cached path is tested against)."""
        self._require_fitted()
        Xs = torch.as_tensor(self._standardise_X(X), dtype=_DTYPE)
        with self._settings(), warnings.catch_warnings():
            warnings.simplefilter("ignore", gpytorch.utils.warnings.GPInputWarning)
            post = self._model(Xs)
            return post.mean.numpy().copy(), post.variance.numpy().copy()

    def predict(self, X) -> Prediction:
        """Posterior predictive distribution (eq. 3.26, 3.27) in target units.

        Parameters
        ----------
        X : (m, d) array_like of float

        Returns
        -------
        Prediction
            ``mean``, ``std_f`` (latent f), ``std_y`` (with the noise), ``q05``, ``q95``, each ``(m,)``
            float64; log-normal under ``target_transform="log"`` (see :func:`predictive_distribution`).
        """
        mean_s, var_s = self.latent(X)
        scale2 = self._y_std ** 2
        return predictive_distribution(mean_s * self._y_std + self._y_mean, np.maximum(var_s, 0.0) * scale2,
                                       self._noise_value * scale2, self.target_transform)

    # -- state --------------------------------------------------------------------------------------

    def info(self) -> dict:
        """Scalars to log: kernel (name), outputscale, lengthscale (mean over dimensions if ARD), noise
        (standardised units), rq_alpha (rational quadratic only), lml (total exact log marginal
        likelihood of the standardised training targets at the optimum, nats, not per sample), n_train,
        n_features, max_cholesky_size, iterations, optimise_seconds, fit_seconds, target_transform,
        jitter (absolute, added to the diagonal of the cached factor) and jitter_escalations; and the
        optimiser's end at the kept start (:func:`optimiser_status`): converged, optimizer_success,
        optimizer_status, optimizer_message, projected_gradient and pgtol. A model saved before these
        were recorded has none of them.

        With :attr:`speed_input`: lengthscale (and rq_alpha) are the texture kernel's; speed_lengthscale
        (``l_v``) and speed_slope (the prior mean's ``a``) are in standardised units (the m/s column and the
        target standardised on the training set); speed_lengthscale_mps is ``l_v`` in m/s and
        speed_slope_per_mps ``a`` in fitted-target units per m/s (see
        :meth:`~tcp.gp.fitted.FittedGP._hyper_info`)."""
        self._require_fitted()
        return dict(self._info)

    def get_state(self) -> dict:
        """Plain values and numpy arrays that rebuild the fitted posterior (see :meth:`from_state`)."""
        self._require_fitted()
        return {
            **self._state_head(),
            "X_train": self._X.copy(),
            "y_train": self._y.copy(),
            "x_mean": self._x_mean.copy(),
            "x_std": self._x_std.copy(),
            "y_mean": self._y_mean,
            "y_std": self._y_std,
            "info": dict(self._info),
        }

    @classmethod
    def from_state(cls, state: dict) -> "ExactGPRegressor":
        """Rebuild a fitted regressor from :meth:`get_state` without refitting (the posterior is cached
        again from the saved training data and hyperparameters: one Cholesky factorisation)."""
        try:
            kernel_cls = resolve_class(state["kernel"]["class"], "kernel", "build")
            kernel = kernel_cls(**state["kernel"]["config"])
            self = cls(kernel=kernel, **state["config"])
            self._X = np.asarray(state["X_train"], dtype=np.float64)
            self._y = np.asarray(state["y_train"], dtype=np.float64)
            self._x_mean = np.asarray(state["x_mean"], dtype=np.float64)
            self._x_std = np.asarray(state["x_std"], dtype=np.float64)
            self._y_mean, self._y_std = float(state["y_mean"]), float(state["y_std"])
            params = state["params"]
            info = dict(state.get("info", {}))
        except KeyError as e:
            raise ValueError(f"exact GP state lacks the field {e.args[0]!r}") from None
        except OverflowError as e:  # e.g. an infinite max_cholesky_size
            raise ValueError(f"exact GP state holds an out-of-range value: {e}") from None
        _check_state_arrays(self._X, self._y, self._x_mean, self._x_std, self._y_mean, self._y_std)
        if not isinstance(params, dict):
            raise ValueError(f"exact GP state field 'params' must be a mapping of named arrays, got {type(params).__name__}")
        Xs, ys = self._standardised()
        try:  # torch reports a parameter of the wrong shape, or a covariance that is not positive definite, so
            model, likelihood = self._build(Xs, ys)
            model.load_state_dict({k: torch.as_tensor(np.asarray(v), dtype=_DTYPE) for k, v in params.items()})
            model.eval()
            likelihood.eval()
            self._model, self._likelihood = model, likelihood
            cache = self._cache_posterior(Xs, ys)
        except RuntimeError as e:
            raise ValueError(f"exact GP state does not rebuild its posterior: {' '.join(str(e).split())}") from None
        self._info = info or {**self._hyper_info(), "n_train": self._X.shape[0]}
        self._info.update(cache)
        return self


def _check_state_arrays(X, y, x_mean, x_std, y_mean, y_std) -> None:
    """ValueError unless a saved GP's training arrays agree: X (n, d) with n >= 1, y (n,), x_mean and x_std
    (d,), all finite, the standard deviations > 0."""
    if X.ndim != 2 or X.shape[0] < 1 or X.shape[1] < 1:
        raise ValueError(f"GP state 'X_train' must have shape (n, d) with n, d >= 1, got {X.shape}")
    n, d = X.shape
    for name, a, shape in (("y_train", y, (n,)), ("x_mean", x_mean, (d,)), ("x_std", x_std, (d,))):
        if a.shape != shape:
            raise ValueError(f"GP state {name!r} must have shape {shape} to match X_train {X.shape}, got {a.shape}")
    for name, a in (("X_train", X), ("y_train", y), ("x_mean", x_mean), ("x_std", x_std), ("y_mean", y_mean), ("y_std", y_std)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"GP state {name!r} holds non-finite values")
    if not (np.all(x_std > 0) and y_std > 0):
        raise ValueError("GP state 'x_std' and 'y_std' must be > 0")


@dataclass
class ExactGPConfig:
    _target_: str = "tcp.gp.exact.ExactGPRegressor"
    kernel: Any = None
    max_cholesky_size: int = 100000
    optimizer: str = "lbfgs"
    max_iter: int = 200
    restarts: int = 0
    seed: int = 0
    min_noise: float = 1e-6
    min_samples: int = 3
    target_transform: str = "none"
    speed_input: bool = False  # X's last column is the window speed (m/s): tcp.gp.kernels.SpeedProductKernel
