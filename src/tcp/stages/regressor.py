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
    """Predictive distribution per test point, each field ``(m,)`` float64 in target units.

    ``mean`` and ``std_y`` are the mean and std of a new observation *y*; ``std_f`` is the std of the
    latent function. ``q05`` / ``q95`` (optional, ``None`` where a regressor does not provide them) are
    the 5 % and 95 % quantiles of *y*: ``mean -+ z std_y`` for a Gaussian predictive, the exact
    log-normal quantiles under ``target_transform="log"``.

    Under a target transform ``z = T(y)`` (``transform="log"``: ``z = log y``) the predictive of ``z`` is
    Gaussian, ``N(z_mean, z_std^2)``; ``z_mean`` / ``z_std`` carry it so that intervals and densities are
    exact (:meth:`interval`, :func:`tcp.evaluate.regression_metrics`), not Gaussian approximations from
    ``mean`` and ``std_y``. For ``transform="none"`` they are ``None`` (``z`` is ``y``).
    """

    mean: np.ndarray
    std_f: np.ndarray
    std_y: np.ndarray
    q05: np.ndarray | None = None
    q95: np.ndarray | None = None
    transform: str = "none"
    z_mean: np.ndarray | None = None
    z_std: np.ndarray | None = None

    def interval(self, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
        """The central ``level`` predictive interval of *y*: exact under the target transform."""
        from scipy.stats import norm

        z = float(norm.ppf(0.5 + level / 2))
        if self.transform == "log" and self.z_mean is not None:
            return np.exp(self.z_mean - z * self.z_std), np.exp(self.z_mean + z * self.z_std)
        return self.mean - z * self.std_y, self.mean + z * self.std_y


class Regressor(Protocol):
    def fit(self, X: np.ndarray, y: np.ndarray) -> "Regressor": ...

    def predict(self, X: np.ndarray) -> Prediction: ...

    def get_state(self) -> dict: ...

    def info(self) -> dict: ...


# ---- built-in stages below ----------------------------------------------------------------------

import importlib
import math
import time
import warnings
from statistics import NormalDist
from typing import Any

import gpytorch
import torch

from tcp.stages import StageSpec

_DTYPE = torch.float64
_PREDICT_CHUNK = 2048  # test rows per GPyTorch call: bounds the (m, n) test-train covariance in memory


# ---- kernels (Hydra group regressor/kernel, stage kind "kernel") ----------------------------------


def _sq_dist(a: np.ndarray, b: np.ndarray, b_sq: np.ndarray) -> np.ndarray:
    """``|a_i - b_j|^2`` ``(len(a), len(b))``, with ``b_sq = (b * b).sum(1)`` given (kept between calls)."""
    r2 = (a * a).sum(1)[:, None] + b_sq[None, :] - 2.0 * (a @ b.T)
    np.maximum(r2, 0.0, out=r2)
    return r2


def _exp(x):
    """``exp`` of a numpy array or a torch tensor (keeping its graph)."""
    return torch.exp(x) if isinstance(x, torch.Tensor) else np.exp(x)


def _in_place_ok(*values) -> bool:
    """True where a kernel formula may evaluate with in-place torch operations: every array is a torch
    tensor outside any autograd graph and every shape parameter a plain number. Each avoided temporary is
    one fewer pass over, and allocation of, an n x n matrix (42 MB at n = 2300), which is where a fit's
    evaluation spends its time outside LAPACK; the expressions are the same as the plain ones (tested)."""
    grad = torch.is_grad_enabled()
    for v in values:
        if isinstance(v, torch.Tensor):
            if v.ndim == 0 or (grad and v.requires_grad):
                return False
        elif v is not None and not isinstance(v, (int, float)):
            return False
    return any(isinstance(v, torch.Tensor) for v in values)


class ScaledKernel:
    """A stationary base kernel times an output scale: ``k(x, x') = sigma^2 * r(|x - x'| / lambda)``.

    Subclasses set ``name`` and implement :meth:`base` (the GPyTorch base kernel, which defines the
    model) and :meth:`formula` (the same function of the scaled distance, for numpy arrays and torch
    tensors alike); :meth:`build` wraps the base kernel in ``gpytorch.kernels.ScaleKernel``. Adding a
    kernel is a subclass, a config dataclass and a :class:`~tcp.stages.StageSpec` (see
    ``Matern52Kernel``). A subclass without a ``formula`` still works: every kernel matrix then comes
    from GPyTorch.

    Parameters
    ----------
    ard : bool
        One length scale per input dimension (automatic relevance determination) instead of one shared.
    """

    name: str = ""
    uses_r: bool = False
    """Whether :meth:`formula` needs the scaled distance ``r`` itself (Matern), not only ``r2 = r^2``."""

    def __init__(self, ard: bool = False):
        self.ard = bool(ard)

    def base(self, d: int) -> gpytorch.kernels.Kernel:
        raise NotImplementedError

    def build(self, d: int) -> gpytorch.kernels.ScaleKernel:
        """A fresh, float64 ``ScaleKernel(base)`` for inputs with ``d`` features."""
        if int(d) < 1:
            raise ValueError(f"kernel {self.name}: number of input features must be >= 1, got {d}")
        return gpytorch.kernels.ScaleKernel(self.base(int(d))).to(_DTYPE)

    def get_config(self) -> dict:
        """Plain values that rebuild this kernel: ``type(self)(**get_config())``."""
        return {"ard": self.ard}

    def _ard_dims(self, d):
        return d if self.ard else None

    def formula(self, r2, r, **shape):
        """The base kernel as a function of ``r2 = |x - x'|^2 / lambda^2`` (and ``r = sqrt(r2)`` where
        :attr:`uses_r`; else ``None``), numpy or torch, with the shape parameters of
        :meth:`shape_params` as keywords. Tested against GPyTorch's own matrices."""
        raise NotImplementedError

    def shape_params(self, base) -> dict:
        """The fitted base kernel's shape parameters as torch scalars (in the graph), e.g. RQ's alpha."""
        return {}

    def profile(self, r2: np.ndarray, base) -> np.ndarray:
        """:meth:`formula` in numpy float64 at the fitted shape parameters of ``base`` (the GPyTorch base
        kernel). Used on the prediction path, where a GPyTorch call costs more than the arithmetic."""
        shape = {k: float(v.detach().reshape(())) for k, v in self.shape_params(base).items()}
        return self.formula(r2, np.sqrt(r2) if self.uses_r else None, **shape)

    def train_distances(self, Xs: torch.Tensor) -> dict | None:
        """The pairwise squared distances of the training inputs (and the distances, where
        :attr:`uses_r`), computed once per fit, for :meth:`matrix_from_distances`; ``None`` where the
        kernel has no torch formula or is ARD (then GPyTorch computes every matrix)."""
        if self.ard:
            return None
        try:
            one = torch.ones(1, dtype=_DTYPE)
            shape = {k: 1.0 for k in self.shape_params(self.base(1))}
            self.formula_grad(one, one, self.formula(one, one, **shape), **shape)
        except NotImplementedError:
            return None
        with torch.no_grad():
            sq = (Xs * Xs).sum(1)
            d2 = sq[:, None] + sq[None, :] - 2.0 * (Xs @ Xs.T)
            d2.clamp_(min=0.0)
            d2.fill_diagonal_(0.0)
        return {"d2": d2, "d": d2.sqrt() if self.uses_r else None}

    def formula_grad(self, r2, r, rho, **shape) -> dict:
        """Elementwise derivatives of :meth:`formula` (value ``rho`` at ``r2``, ``r``): key
        ``"log_lengthscale"`` (``d rho / d log lambda``) and one key per shape parameter. Used by the
        fit's analytic gradient; tested against autograd of :meth:`formula`."""
        raise NotImplementedError

    def cross_numpy(self, covar_module, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``k(A, B)`` ``(len(A), len(B))`` in numpy float64 from the GPyTorch ``ScaleKernel``'s values."""
        ell = covar_module.base_kernel.lengthscale.detach().numpy().reshape(-1)
        b = B / ell
        r2 = _sq_dist(A / ell, b, (b * b).sum(1))
        return float(covar_module.outputscale.detach()) * self.profile(r2, covar_module.base_kernel)

    def numpy_profile(self, base):
        """:meth:`profile` as a function of ``r2`` alone, with the shape parameters read once (for a
        fitted, fixed kernel); ``None`` where the kernel has no numpy form."""
        try:
            shape = {k: float(v.detach().reshape(())) for k, v in self.shape_params(base).items()}
            self.formula(np.zeros(1), np.zeros(1), **shape)
            return lambda r2: self.formula(r2, np.sqrt(r2) if self.uses_r else None, **shape)
        except NotImplementedError:
            pass
        try:
            self.profile(np.zeros((1, 1)), base)
            return lambda r2: self.profile(r2, base)
        except (NotImplementedError, AttributeError):
            return None

    def __repr__(self):
        return f"{type(self).__name__}(ard={self.ard})"


class RbfKernel(ScaledKernel):
    """Squared exponential, ``sigma^2 exp(-|x - x'|^2 / (2 lambda^2))`` (thesis eq. 3.21)."""

    name = "rbf"

    def base(self, d):
        return gpytorch.kernels.RBFKernel(ard_num_dims=self._ard_dims(d))

    def formula(self, r2, r):
        if _in_place_ok(r2):
            return torch.mul(r2, -0.5).exp_()
        return _exp(-0.5 * r2)

    def formula_grad(self, r2, r, rho):
        return {"log_lengthscale": rho * r2}


class MaternKernel(ScaledKernel):
    """Matern kernel of smoothness ``nu`` (a class attribute: 0.5, 1.5 or 2.5) with output scale."""

    nu: float = 2.5
    uses_r = True

    def base(self, d):
        return gpytorch.kernels.MaternKernel(nu=self.nu, ard_num_dims=self._ard_dims(d))

    def formula(self, r2, r):
        if self.nu not in (0.5, 1.5, 2.5):
            raise NotImplementedError
        if _in_place_ok(r2, r):  # the same expressions, with two n x n temporaries
            e = torch.mul(r, -math.sqrt(2 * self.nu)).exp_()
            if self.nu == 0.5:
                return e
            poly = torch.mul(r, math.sqrt(2 * self.nu)).add_(1.0)
            if self.nu == 2.5:
                poly.add_(r2, alpha=5.0 / 3.0)
            return poly.mul_(e)
        if self.nu == 0.5:
            return _exp(-r)
        if self.nu == 1.5:
            return (1.0 + math.sqrt(3) * r) * _exp(-math.sqrt(3) * r)
        return (1.0 + math.sqrt(5) * r + 5.0 / 3.0 * r2) * _exp(-math.sqrt(5) * r)

    def formula_grad(self, r2, r, rho):
        # d rho / d log lambda = -r d rho / dr  (r = d / lambda)
        if self.nu == 0.5:
            return {"log_lengthscale": rho * r}
        if self.nu not in (1.5, 2.5):
            raise NotImplementedError
        if _in_place_ok(r2, r, rho):
            g = torch.mul(r, -math.sqrt(2 * self.nu)).exp_().mul_(r2)
            if self.nu == 1.5:
                return {"log_lengthscale": g.mul_(3.0)}
            return {"log_lengthscale": g.mul_(torch.mul(r, math.sqrt(5)).add_(1.0)).mul_(5.0 / 3.0)}
        if self.nu == 1.5:
            return {"log_lengthscale": 3.0 * r2 * _exp(-math.sqrt(3) * r)}
        return {"log_lengthscale": 5.0 / 3.0 * r2 * (1.0 + math.sqrt(5) * r) * _exp(-math.sqrt(5) * r)}


class Matern12Kernel(MaternKernel):
    """Matern nu = 1/2 (exponential), ``sigma^2 exp(-r)``, ``r = |x - x'| / lambda``, with output scale."""

    name = "matern12"
    nu = 0.5


class Matern32Kernel(MaternKernel):
    """Matern nu = 3/2, ``sigma^2 (1 + sqrt(3) r) exp(-sqrt(3) r)``, with output scale."""

    name = "matern32"
    nu = 1.5


class Matern52Kernel(MaternKernel):
    """Matern nu = 5/2, ``sigma^2 (1 + sqrt(5) r + 5 r^2 / 3) exp(-sqrt(5) r)``, with output scale."""

    name = "matern52"
    nu = 2.5


class RationalQuadraticKernel(ScaledKernel):
    """Rational quadratic, ``sigma^2 (1 + r^2 / (2 alpha))^(-alpha)``, ``r = |x - x'| / lambda``: a scale
    mixture of squared exponentials; the shape ``alpha`` (> 0) is a hyperparameter fitted with the others
    (``alpha -> inf`` is the squared exponential)."""

    name = "rq"

    def base(self, d):
        return gpytorch.kernels.RQKernel(ard_num_dims=self._ard_dims(d))

    def shape_params(self, base):
        return {"alpha": base.alpha.reshape(())}

    def formula(self, r2, r, alpha):
        if _in_place_ok(r2, alpha):  # exp(-alpha log1p(b)): one n x n temporary, no pow
            return torch.mul(r2, 0.5 / alpha).log1p_().mul_(-alpha).exp_()
        return (1.0 + r2 / (2.0 * alpha)) ** (-alpha)

    def formula_grad(self, r2, r, rho, alpha):
        if _in_place_ok(r2, rho, alpha):
            b = torch.mul(r2, 0.5 / alpha)
            inv = torch.add(b, 1.0).reciprocal_()  # 1 / (1 + b)
            d_ell = torch.mul(r2, rho).mul_(inv)
            d_alpha = inv.mul_(b).sub_(b.log1p_()).mul_(rho)  # rho (b / (1 + b) - log1p(b))
            return {"log_lengthscale": d_ell, "alpha": d_alpha}
        b = r2 / (2.0 * alpha)
        onep = 1.0 + b
        log1p = torch.log1p if isinstance(b, torch.Tensor) else np.log1p
        return {"log_lengthscale": r2 * rho / onep, "alpha": rho * (b / onep - log1p(b))}


@dataclass
class RbfKernelConfig:
    _target_: str = "tcp.stages.regressor.RbfKernel"
    ard: bool = False


@dataclass
class Matern12KernelConfig:
    _target_: str = "tcp.stages.regressor.Matern12Kernel"
    ard: bool = False


@dataclass
class Matern32KernelConfig:
    _target_: str = "tcp.stages.regressor.Matern32Kernel"
    ard: bool = False


@dataclass
class Matern52KernelConfig:
    _target_: str = "tcp.stages.regressor.Matern52Kernel"
    ard: bool = False


@dataclass
class RationalQuadraticKernelConfig:
    _target_: str = "tcp.stages.regressor.RationalQuadraticKernel"
    ard: bool = False


# ---- exact GP -------------------------------------------------------------------------------------


class _GPModel(gpytorch.models.ExactGP):
    """Zero-mean exact GP: the targets are standardised on the training set, so their mean is 0 by
    construction (and the thesis's eq. 3.26 is the zero-mean posterior); a ConstantMean would add a
    hyperparameter that the standardisation has already fixed."""

    def __init__(self, train_x, train_y, likelihood, covar_module):
        super().__init__(train_x, train_y, likelihood)
        self.mean_module = gpytorch.means.ZeroMean()
        self.covar_module = covar_module

    def forward(self, x):
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


def _cholesky_in_place(K: torch.Tensor) -> tuple[torch.Tensor, bool]:
    """Lower Cholesky factor of a symmetric, C-contiguous ``K``, computed in ``K``'s memory by LAPACK
    ``potrf`` through SciPy (OpenBLAS), zeros above the diagonal. Returns ``(L, ok)``; ``ok`` is False
    where ``K`` is not positive definite (``L`` is then meaningless).

    A C-ordered symmetric matrix is its own Fortran-ordered transpose, so the upper factor LAPACK writes
    in Fortran order reads as the lower factor in C order: no copy. Measured at n = 2300 on an AMD EPYC:
    114 ms, against 148 ms for ``torch.linalg.cholesky_ex`` (MKL), which also allocates the factor."""
    from scipy.linalg import lapack

    if not K.is_contiguous():
        raise ValueError("_cholesky_in_place needs a C-contiguous matrix")
    U, info = lapack.dpotrf(K.numpy().T, lower=0, overwrite_a=1, clean=1)
    if not np.shares_memory(U, K.numpy()):  # SciPy copied after all: keep the factor it returned
        return torch.from_numpy(np.ascontiguousarray(U.T)), info == 0
    return K, info == 0


def _cholesky_solve_vector(L: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``(L L^T)^{-1} y`` for a C-contiguous lower factor, by LAPACK ``potrs`` (SciPy): 7 ms at
    n = 2300 against 31 ms for ``torch.cholesky_solve`` (MKL) on an AMD EPYC."""
    from scipy.linalg import lapack

    x, info = lapack.dpotrs(L.numpy().T, y.detach().numpy(), lower=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"potrs failed (info={info})")
    return torch.from_numpy(x)


def _inverse_from_cholesky(L: torch.Tensor) -> torch.Tensor:
    """One triangle of ``(L L^T)^{-1}`` for a lower Cholesky factor ``L`` (zeros above its diagonal), by
    LAPACK ``potri`` through SciPy (OpenBLAS), with zeros in the other triangle.

    ``torch.cholesky_inverse`` (MKL) computes the same numbers in 2.3x the time on an AMD EPYC (0.53 s
    against 0.23 s at n = 2300, measured): MKL's fast code paths are Intel-only, and this is the largest
    cost of an L-BFGS evaluation. Which triangle comes back depends on ``L``'s memory order; callers
    contract it with symmetric matrices (:func:`_sum_symmetric_product`) or expand it
    (:func:`_symmetric_from_triangle`)."""
    from scipy.linalg import lapack

    Ln = L.detach().numpy()
    if Ln.flags.f_contiguous:
        inv, info = lapack.dpotri(Ln, lower=1)
    else:  # C-ordered lower factor = Fortran-ordered upper factor of the same matrix
        inv, info = lapack.dpotri(np.ascontiguousarray(Ln).T, lower=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"the Cholesky factor is singular (potri info={info})")
    return torch.from_numpy(inv)


def _sum_symmetric_product(T: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    """``sum(A * X)`` for symmetric ``A`` given by one triangle ``T`` (zeros in the other) and a
    symmetric, C-contiguous ``X``: ``2 sum(T * X) - sum(diag(T) diag(X))``."""
    Tc = T if T.is_contiguous() else T.mT  # the transpose of a triangle is the mirror triangle
    return 2.0 * torch.dot(Tc.reshape(-1), X.reshape(-1)) - torch.dot(T.diagonal(), X.diagonal())


def _symmetric_from_triangle(T: torch.Tensor) -> torch.Tensor:
    """The full symmetric matrix whose one triangle is ``T`` (zeros in the other)."""
    A = T + T.mT
    A.diagonal().sub_(T.diagonal())
    return A


class _GaussianLML(torch.autograd.Function):
    """Exact log marginal likelihood ``log N(y | 0, K + s I)`` by Cholesky, with the analytic gradient
    ``dL/dK = (alpha alpha^T - (K + s I)^{-1}) / 2`` (Rasmussen & Williams eq. 5.9) and
    ``dL/ds = tr(dL/dK)``.

    Autograd through ``torch.linalg.cholesky`` costs about ten Cholesky factorisations; this costs the
    factorisation and one inverse from the factor (LAPACK potri, :func:`_inverse_from_cholesky`;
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
        return G, G.diagonal().sum(), None


def _buffer(distances: dict, name: str) -> torch.Tensor:
    """An n x n float64 work buffer named ``name``, kept in the fit's ``distances`` dict (created on first
    use, the shape of ``distances["d2"]``)."""
    work = distances.setdefault("work", {})
    if name not in work:
        work[name] = torch.empty_like(distances["d2"])
    return work[name]


class _IsotropicLML(torch.autograd.Function):
    """Exact LML of an isotropic kernel whose matrix is ``sigma^2 rho(d / lambda) + sigma_n^2 I`` for
    fixed training distances ``d`` (:meth:`ScaledKernel.train_distances`), with the analytic gradient
    in ``sigma^2``, ``lambda``, ``sigma_n^2`` and the shape parameters:
    ``dL/dtheta = (alpha^T (dK/dtheta) alpha - sum(K^{-1} * dK/dtheta)) / 2`` (R&W eq. 5.9), each a
    matrix-vector product and one dot product over the n^2 entries; ``dK/dtheta`` comes from the
    kernel's :meth:`~ScaledKernel.formula_grad`. Replaces GPyTorch recomputing the distances and
    autograd through the kernel graph (three times the elementwise passes) at every L-BFGS evaluation.
    Inputs after ``y`` are 0-d tensors; ``shape_names`` names the trailing ones."""

    @staticmethod
    def forward(ctx, kernel, distances, y, shape_names, outputscale, lengthscale, noise, *shape):
        s, ell, sn = float(outputscale), float(lengthscale), float(noise)
        sh = {k: float(v) for k, v in zip(shape_names, shape)}
        # r2, r and K in buffers kept across the fit's evaluations (each backward runs before the next
        # forward): a fresh n x n tensor per evaluation costs its allocation and page faults each time
        r2 = torch.mul(distances["d2"], 1.0 / (ell * ell), out=_buffer(distances, "r2"))
        r = torch.mul(distances["d"], 1.0 / ell, out=_buffer(distances, "r")) if kernel.uses_r else None
        rho = kernel.formula(r2, r, **sh)
        K = torch.mul(rho, s, out=_buffer(distances, "K"))
        K.diagonal().add_(sn)
        L, ok = _cholesky_in_place(K)
        del K
        ctx.meta = (kernel, shape_names, s, ell, sh)
        if not ok:
            ctx.failed = True
            return y.new_tensor(-math.inf)
        ctx.failed = False
        alpha = _cholesky_solve_vector(L, y)
        n = y.shape[0]
        lml = -0.5 * torch.dot(y, alpha) - torch.log(torch.diagonal(L)).sum() - 0.5 * n * math.log(2 * math.pi)
        ctx.save_for_backward(L, alpha, rho, r2, r if r is not None else torch.empty(0))
        return lml

    @staticmethod
    def backward(ctx, grad):
        if ctx.failed:
            raise RuntimeError("the training covariance is not positive definite at these hyperparameters")
        kernel, shape_names, s, ell, sh = ctx.meta
        L, alpha, rho, r2, r = ctx.saved_tensors
        Kinv_tri = _inverse_from_cholesky(L)  # one triangle of K^{-1}

        def contract(X):  # sum(G * X), G = (alpha alpha^T - K^{-1}) / 2, X symmetric
            return 0.5 * (torch.dot(alpha, X @ alpha) - _sum_symmetric_product(Kinv_tri, X))

        d_rho = kernel.formula_grad(r2, r if kernel.uses_r else None, rho, **sh)
        g_s = contract(rho)
        g_ell = s * contract(d_rho["log_lengthscale"]) / ell
        g_noise = 0.5 * (torch.dot(alpha, alpha) - torch.diagonal(Kinv_tri).sum())
        g_shape = [grad * s * contract(d_rho[k]) for k in shape_names]
        return (None, None, None, None, grad * g_s, grad * g_ell, grad * g_noise, *g_shape)


JITTERS = (0.0, 1e-8, 1e-6, 1e-4)
"""Jitter tried in turn on the diagonal of a training covariance, times its mean diagonal."""


def cholesky_with_jitter(K: torch.Tensor, jitters=JITTERS):
    """Lower Cholesky factor of ``K + j I``, trying the relative jitters in turn.

    Parameters
    ----------
    K : (n, n) torch.Tensor, float64
        Symmetric training covariance (noise included).
    jitters : sequence of float
        Jitter to try, relative to ``mean(diag(K))``; the first that factors wins.

    Returns
    -------
    L : (n, n) torch.Tensor
    jitter : float
        The absolute jitter added to the diagonal (0.0 when ``K`` factored as it is).
    escalations : int
        How many jitter levels failed before one worked.

    Raises
    ------
    ValueError
        When ``K`` does not factor even with the largest jitter.
    """
    scale = float(torch.diagonal(K).mean())
    if not math.isfinite(scale) or scale <= 0:
        raise ValueError(f"the training covariance has mean diagonal {scale!r}; expected a finite value > 0")
    eye = torch.eye(K.shape[0], dtype=K.dtype)
    for escalations, rel in enumerate(jitters):
        jitter = rel * scale
        L, info = torch.linalg.cholesky_ex(K + jitter * eye if jitter else K)
        if int(info) == 0:
            return L, jitter, escalations
    raise ValueError(
        f"the {K.shape[0]} x {K.shape[0]} training covariance is not positive definite even with jitter "
        f"{jitters[-1]:g} x mean diagonal ({jitters[-1] * scale:.3g}) on the diagonal; tried relative jitters "
        f"{list(jitters)}. Check for duplicated inputs with a near-zero noise (raise min_noise)"
    )


def _check_X(X, name="X"):
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array (n_samples, n_features) of float, got shape {X.shape}")
    bad = ~np.isfinite(X)
    if bad.any():
        rows, cols = np.nonzero(bad)
        where = ", ".join(f"({r}, {c})" for r, c in zip(rows[:5], cols[:5]))
        more = " ..." if rows.size > 5 else ""
        raise ValueError(
            f"{name} holds {int(bad.sum())} non-finite value(s) (NaN or inf) in {np.unique(rows).size} row(s); "
            f"first at (row, column) {where}{more}; expected finite features"
        )
    return X


def _check_y(y, n):
    y = np.asarray(y, dtype=np.float64)
    if y.ndim == 2 and y.shape[1] == 1:
        y = y[:, 0]
    if y.ndim != 1 or y.shape[0] != n:
        raise ValueError(f"y must have shape ({n},) to match X's {n} rows, got shape {y.shape}")
    bad = ~np.isfinite(y)
    if bad.any():
        rows = np.nonzero(bad)[0]
        raise ValueError(
            f"y holds {int(bad.sum())} non-finite value(s) (NaN or inf); first at index "
            f"{', '.join(map(str, rows[:5]))}{' ...' if rows.size > 5 else ''}; expected finite targets"
        )
    return y


def registered_targets(kind: str) -> set[str]:
    """The ``_target_`` of every stage of ``kind``: those tcp itself declares here (:func:`stage_specs`) and
    those of the installed ``tcp.stages`` entry points.

    Raises
    ------
    tcp.errors.ConfigError
        An entry point fails to load (naming it and its distribution): a broken plugin is reported, not
        skipped.
    """
    from tcp.plugins import registered_configs

    own = {spec.config.__dataclass_fields__["_target_"].default for spec in stage_specs() if spec.kind == kind}
    return own | set(registered_configs(kind))


def resolve_class(dotted: str, kind: str, required: str):
    """Import the class named ``package.module.Name`` read from a saved state, after checking it.

    Only the ``_target_`` of a registered stage of ``kind`` is imported (:func:`registered_targets`; not
    any name under ``tcp.``): a state file must not make us import or call anything else. The class must
    have the attribute ``required``.
    """
    dotted = str(dotted)
    module, _, attr = dotted.rpartition(".")
    allowed = registered_targets(kind)
    if dotted not in allowed:
        raise ValueError(f"{kind} class {dotted!r} is not a registered {kind} stage; registered: {sorted(allowed)}")
    try:
        obj = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"cannot import {kind} class {dotted!r}: {e}") from None
    if not callable(getattr(obj, required, None)):
        raise ValueError(f"{kind} class {dotted!r} has no {required}()")
    return obj


TARGET_TRANSFORMS = ("none", "log")
_Z95 = NormalDist().inv_cdf(0.95)  # 1.6448536...: the 5 % / 95 % quantiles are mu -+ _Z95 sigma


def transform_target(y: np.ndarray, transform: str) -> np.ndarray:
    """The target the GP is fitted on: ``y`` itself, or ``log(y)`` for ``transform="log"``.

    Raises ``ValueError`` for an unknown transform, or for ``log`` with any ``y <= 0`` (saying how many).
    """
    if transform == "none":
        return y
    if transform == "log":
        bad = ~(y > 0)
        if bad.any():
            rows = np.nonzero(bad)[0]
            raise ValueError(
                f"target_transform='log' needs y > 0, got {int(bad.sum())} of {y.size} value(s) <= 0 (first at index "
                f"{', '.join(map(str, rows[:5]))}{' ...' if rows.size > 5 else ''}, value {y[rows[0]]!r}); "
                f"use target_transform='none' or shift the target"
            )
        return np.log(y)
    raise ValueError(f"target_transform {transform!r} is unknown; allowed: {list(TARGET_TRANSFORMS)}")


def predictive_distribution(mu, var_f, noise, transform: str = "none") -> Prediction:
    """Predictive mean, stds and 5 %/95 % quantiles of *y* from a Gaussian posterior of the fitted target.

    Parameters
    ----------
    mu, var_f : (m,) ndarray of float64
        Posterior mean and variance of the latent function, in the units of the fitted target
        (``y``, or ``log y`` under ``transform="log"``).
    noise : float
        Noise variance in the same units.
    transform : {"none", "log"}

    Returns
    -------
    Prediction
        ``"none"``: ``mean = mu``, ``std_f = sqrt(var_f)``, ``std_y = sqrt(var_f + noise)``, quantiles
        ``mu -+ 1.645 std_y``. ``"log"``: with ``s^2 = var_f + noise``, *y* is log-normal:
        ``mean = exp(mu + s^2 / 2)``, ``std_y = sqrt((exp(s^2) - 1) exp(2 mu + s^2))``, quantiles
        ``exp(mu -+ 1.645 s)``; ``std_f`` is the same log-normal std with ``var_f`` (that of ``exp(f)``).
    """
    var_f = np.maximum(np.asarray(var_f, dtype=np.float64), 0.0)
    mu = np.asarray(mu, dtype=np.float64)
    var_y = var_f + float(noise)
    if transform == "none":
        std_y = np.sqrt(var_y)
        return Prediction(mean=mu, std_f=np.sqrt(var_f), std_y=std_y, q05=mu - _Z95 * std_y, q95=mu + _Z95 * std_y)
    if transform == "log":
        s_y = np.sqrt(var_y)
        return Prediction(
            transform="log", z_mean=mu, z_std=s_y,
            mean=np.exp(mu + var_y / 2),
            std_f=np.sqrt(np.expm1(var_f) * np.exp(2 * mu + var_f)),
            std_y=np.sqrt(np.expm1(var_y) * np.exp(2 * mu + var_y)),
            q05=np.exp(mu - _Z95 * s_y),
            q95=np.exp(mu + _Z95 * s_y),
        )
    raise ValueError(f"target_transform {transform!r} is unknown; allowed: {list(TARGET_TRANSFORMS)}")


_TRMV_MAX = 4
"""Up to this many test points, ``L^{-1} K_*^T`` is one BLAS ``trmv`` per point (measured faster than
one ``trmm`` for 2 points at n = 2300)."""


def _inverse_lower(L: np.ndarray) -> np.ndarray:
    """``L^{-1}`` of a lower Cholesky factor, Fortran-ordered, by LAPACK ``trtri`` (in place where ``L``
    is Fortran-ordered already). Only the lower triangle is meaningful."""
    from scipy.linalg import lapack

    inv, info = lapack.dtrtri(np.asfortranarray(L), lower=1, overwrite_c=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"the Cholesky factor is singular (trtri info={info})")
    return inv


def _lower_times(Linv: np.ndarray, Ks: np.ndarray) -> np.ndarray:
    """``Linv @ Ks.T`` for a lower-triangular, Fortran-ordered ``Linv`` (n, n) and ``Ks`` (m, n): (n, m)."""
    from scipy.linalg import blas

    if Ks.shape[0] == 1:
        return blas.dtrmv(Linv, Ks[0], lower=1)[:, None]
    if Ks.shape[0] <= _TRMV_MAX:
        return np.stack([blas.dtrmv(Linv, row, lower=1) for row in Ks], axis=1)
    return blas.dtrmm(1.0, Linv, Ks.T, lower=1)


def _built_kernel(kernel, d: int):
    """``kernel.build(d)``, checked: a GPyTorch ``ScaleKernel`` (the output scale is a hyperparameter
    every tcp GP fits and logs), with a clear error naming the kernel otherwise."""
    ck = kernel.build(d)
    if not isinstance(ck, gpytorch.kernels.ScaleKernel):
        raise ValueError(f"kernel {kernel!r}: build(d) must return a gpytorch.kernels.ScaleKernel (wrap the base kernel "
                         f"in one), got {type(ck).__name__}")
    return ck


def _start_hypers(covar_module, outputscale: float, lengthscale: float) -> None:
    """Set the output scale, and the length scale(s) where the base kernel has one (a plugin's base
    kernel may not: e.g. a linear kernel)."""
    covar_module.outputscale = outputscale
    base = covar_module.base_kernel
    if getattr(base, "has_lengthscale", False):
        base.lengthscale = torch.full_like(base.lengthscale, lengthscale)


@torch.no_grad()
def _kernel_info(kernel, covar_module) -> dict:
    """kernel (name), outputscale, lengthscale (mean over dimensions; where the base kernel has one) and
    rq_alpha (rational quadratic) of a fitted ``ScaleKernel``."""
    base = covar_module.base_kernel
    out = {"kernel": getattr(kernel, "name", type(kernel).__name__), "outputscale": float(covar_module.outputscale)}
    if getattr(base, "has_lengthscale", False):
        out["lengthscale"] = float(base.lengthscale.mean())
    if hasattr(base, "alpha"):
        out["rq_alpha"] = float(base.alpha.reshape(()))
    return out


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


class ExactGPRegressor:
    """Exact Gaussian-process regression (SPEC §7, thesis eq. 3.18-3.27), GPyTorch, float64.

    Inputs are standardised per feature and the target is standardised, both on the training set. The
    hyperparameters ``theta = (sigma^2, lambda, sigma_n^2)`` (output scale, length scale(s), noise)
    maximise the exact log marginal likelihood (SciPy's L-BFGS-B in the raw hyperparameters), computed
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

    Notes
    -----
    A constant target (zero standard deviation) raises ``ValueError``: the marginal likelihood of a
    constant is unbounded (sigma^2 -> 0, sigma_n^2 -> min_noise), so any fitted GP would be arbitrary.
    A constant *feature* is left at 0 after standardisation (its std is taken as 1) and has no effect.
    A training covariance that does not factor at the fitted hyperparameters (duplicated inputs with a
    near-zero noise) gets a jitter on its diagonal, escalated through :data:`JITTERS` times its mean
    diagonal; ``info()`` records ``jitter`` (absolute, standardised units) and ``jitter_escalations``.
    """

    OPTIMIZERS = ("lbfgs",)
    PGTOL = 1e-6
    """L-BFGS-B's tolerance on the projected gradient (infinity norm) of ``-LML / n``."""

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
    ):
        if kernel is None:
            kernel = RbfKernel()
        if not callable(getattr(kernel, "build", None)):
            raise ValueError(f"kernel must be a kernel object with build(d) (e.g. RbfKernel()), got {kernel!r}")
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
        self._model = None
        self._info = {}

    # -- configuration ------------------------------------------------------------------------------

    def _config(self):
        return {"max_cholesky_size": self.max_cholesky_size, "optimizer": self.optimizer,
                "max_iter": self.max_iter, "restarts": self.restarts, "seed": self.seed,
                "min_noise": self.min_noise, "min_samples": self.min_samples,
                "target_transform": self.target_transform}

    def _settings(self):
        from contextlib import ExitStack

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
        model = _GPModel(Xs, ys, likelihood, _built_kernel(self.kernel, Xs.shape[1])).to(_DTYPE)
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
        x_mean = X.mean(axis=0)
        x_std = X.std(axis=0)
        x_std = np.where(x_std > 0, x_std, 1.0)
        self._x_mean, self._x_std = x_mean, x_std
        self._y_mean, self._y_std = float(z.mean()), z_std
        self._X, self._y = X.copy(), y.copy()
        Xs, ys = self._standardised()
        model, likelihood = self._build(Xs, ys)

        starts = [self._default_start(d)]
        gen = torch.Generator().manual_seed(self.seed)
        for _ in range(self.restarts):
            starts.append(self._random_start(d, gen))
        best = None
        iterations = evaluations = 0
        for start in starts:
            self._set_hypers(model, likelihood, start)
            lml, its, evals, status = self._optimise(model, likelihood, Xs, ys)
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
        Xs = torch.as_tensor((self._X - self._x_mean) / self._x_std, dtype=_DTYPE)
        z = transform_target(self._y, self.target_transform)
        ys = torch.as_tensor((z - self._y_mean) / self._y_std, dtype=_DTYPE)
        return Xs, ys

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
        _start_hypers(model.covar_module, start["outputscale"], start["lengthscale"])
        likelihood.noise = max(start["noise"], 10 * self.min_noise)

    def _lml(self, model, likelihood, Xs, ys, distances=None):
        """Exact LML at the model's hyperparameters, differentiable in them. With ``distances`` (from
        :meth:`ScaledKernel.train_distances`: an isotropic kernel with a ``formula`` and its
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
        return _GaussianLML.apply(K, noise, ys)

    def _optimise(self, model, likelihood, Xs, ys):
        """Maximise the LML in the raw (unconstrained) hyperparameters by L-BFGS-B (SciPy, the optimiser
        scikit-learn uses). Returns ``(lml, iterations, evaluations, status)``, ``status`` from
        :func:`optimiser_status`.

        ``torch.optim.LBFGS`` converged in as many iterations, but constructing any torch optimiser
        imports ``torch._dynamo`` (2.2 s, measured) — more than a whole fit of the smaller class."""
        from scipy.optimize import minimize

        model.train()
        likelihood.train()
        params = [p for p in list(model.parameters()) if p.requires_grad]
        sizes = [p.numel() for p in params]
        n = ys.shape[0]
        distances = self.kernel.train_distances(Xs) if hasattr(self.kernel, "train_distances") else None
        last = {}  # the LML at the last evaluated point, so the optimum's is not computed twice

        def assign(x):
            with torch.no_grad():
                for p, chunk in zip(params, np.split(x, np.cumsum(sizes)[:-1])):
                    p.copy_(torch.from_numpy(chunk).reshape(p.shape))

        def loss_and_grad(x):
            assign(x)
            for p in params:
                p.grad = None
            lml = self._lml(model, likelihood, Xs, ys, distances)
            last.update(x=x.copy(), lml=float(lml.detach()))
            if not torch.isfinite(lml):
                # outside the positive-definite region: a huge loss, so the line search backs off
                return 1e10, np.zeros_like(x)
            loss = -lml / n
            loss.backward()
            grad = torch.cat([p.grad.reshape(-1) for p in params]).numpy()
            return float(loss.detach()), np.asarray(grad, dtype=np.float64)

        x0 = torch.cat([p.detach().reshape(-1) for p in params]).numpy().astype(np.float64)
        res = minimize(loss_and_grad, x0, jac=True, method="L-BFGS-B",
                       options={"maxiter": self.max_iter, "maxfun": 2 * self.max_iter, "gtol": self.PGTOL,
                                "ftol": 1e-10, "maxcor": 20})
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
        self._alpha = torch.cholesky_solve(ys.unsqueeze(-1), L).squeeze(-1).numpy()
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
        numpy_profile = getattr(self.kernel, "numpy_profile", None)
        has_ell = getattr(ck.base_kernel, "has_lengthscale", False)
        self._profile_np = numpy_profile(ck.base_kernel) if numpy_profile is not None and has_ell else None
        if self._profile_np is not None:
            self._ell = ck.base_kernel.lengthscale.detach().numpy().reshape(-1).copy()
            self._A = Xs.numpy() / self._ell  # training inputs in length-scale units
            self._A_sq = (self._A * self._A).sum(1)
        return {"jitter": float(jitter), "jitter_escalations": int(escalations)}

    def _noise(self):
        return float(self._likelihood.noise.detach().reshape(()))

    def _hyper_info(self):
        return {**_kernel_info(self.kernel, self._model.covar_module), "noise": self._noise()}

    # -- prediction ---------------------------------------------------------------------------------

    def _require_fitted(self):
        if self._model is None:
            raise RuntimeError("ExactGPRegressor is not fitted: call fit(X, y) or from_state(state) first")

    def _standardise_X(self, X) -> np.ndarray:
        X = _check_X(X)
        if X.shape[1] != self._X.shape[1]:
            raise ValueError(f"X has {X.shape[1]} features, the regressor was fitted on {self._X.shape[1]}")
        return (X - self._x_mean) / self._x_std

    def latent(self, X):
        """Posterior mean and variance of the latent ``f`` from the cached posterior, in *standardised*
        units of the fitted target (``(z - y_mean) / y_std``, ``z = y`` or ``log y``).

        ``mean = k_*^T alpha``, ``var_f = k(x_*, x_*) - |L^{-1} k_*|^2`` with ``L^{-1}`` computed once
        at fit time. The product ``L^{-1} k_*`` reads the whole triangle, so its cost is memory traffic
        (21 MB at n = 2300): a few test points go through BLAS ``trmv`` one at a time, which a threaded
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
        were recorded has none of them."""
        self._require_fitted()
        return dict(self._info)

    def get_state(self) -> dict:
        """Plain values and numpy arrays that rebuild the fitted posterior (see :meth:`from_state`)."""
        self._require_fitted()
        return {
            "class": f"{type(self).__module__}.{type(self).__qualname__}",
            "config": self._config(),
            "kernel": {"class": f"{type(self.kernel).__module__}.{type(self.kernel).__qualname__}",
                       "config": dict(self.kernel.get_config())},
            "params": {k: v.detach().numpy().copy() for k, v in self._model.state_dict().items()},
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
    _target_: str = "tcp.stages.regressor.ExactGPRegressor"
    kernel: Any = None
    max_cholesky_size: int = 100000
    optimizer: str = "lbfgs"
    max_iter: int = 200
    restarts: int = 0
    seed: int = 0
    min_noise: float = 1e-6
    min_samples: int = 3
    target_transform: str = "none"


# ---- sparse variational GP -----------------------------------------------------------------------


class _SvgpModel(gpytorch.models.ApproximateGP):
    """Zero-mean SVGP (Hensman et al. 2013): ``M`` learned inducing points, a full-covariance
    natural-parameter variational distribution (for natural-gradient steps), whitened strategy."""

    def __init__(self, inducing_points, covar_module):
        q = gpytorch.variational.NaturalVariationalDistribution(inducing_points.shape[0]).to(_DTYPE)
        strategy = gpytorch.variational.VariationalStrategy(self, inducing_points, q, learn_inducing_locations=True)
        super().__init__(strategy)
        self.mean_module = gpytorch.means.ZeroMean()
        self.covar_module = covar_module

    def forward(self, x):
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


class SvgpRegressor:
    """Sparse variational GP regression past exact scale (GPyTorch ``ApproximateGP``), float64.

    Same contract and the same standardisation as :class:`ExactGPRegressor`. ``num_inducing`` inducing
    inputs start at a seeded random subset of the training inputs and are learned; the variational
    distribution takes natural-gradient steps (``gpytorch.optim.NGD``, rate ``ngd_lr``) and the
    hyperparameters and inducing inputs Adam steps (rate ``lr``), on minibatches of ``batch_size`` for
    ``epochs`` passes, maximising the ELBO. Memory is ``O(batch_size M + M^2)`` beyond the data itself.

    Parameters
    ----------
    kernel : ScaledKernel, optional
        ``None`` means ``RbfKernel()``.
    num_inducing, batch_size, epochs : int
    lr, ngd_lr : float
    seed : int
        Inducing-point initialisation and minibatch order.
    min_noise : float
    min_samples : int
    target_transform : {"none", "log"}
    progress : bool
        Show a tqdm bar over the epochs.
    """

    def __init__(self, kernel: Any = None, num_inducing: int = 512, batch_size: int = 1024, epochs: int = 20,
                 lr: float = 0.01, ngd_lr: float = 0.1, seed: int = 0, min_noise: float = 1e-4,
                 min_samples: int = 3, target_transform: str = "none", progress: bool = False):
        if kernel is None:
            kernel = RbfKernel()
        if not callable(getattr(kernel, "build", None)):
            raise ValueError(f"kernel must be a kernel object with build(d) (e.g. RbfKernel()), got {kernel!r}")
        if target_transform not in TARGET_TRANSFORMS:
            raise ValueError(f"target_transform {target_transform!r} is unknown; allowed: {list(TARGET_TRANSFORMS)}")
        for key, value, low in (("num_inducing", num_inducing, 1), ("batch_size", batch_size, 1),
                                ("epochs", epochs, 1), ("min_samples", min_samples, 1)):
            if int(value) < low:
                raise ValueError(f"{key} must be >= {low}, got {value}")
        for key, value in (("lr", lr), ("ngd_lr", ngd_lr), ("min_noise", min_noise)):
            if not float(value) > 0:
                raise ValueError(f"{key} must be > 0, got {value}")
        self.kernel = kernel
        self.num_inducing, self.batch_size, self.epochs = int(num_inducing), int(batch_size), int(epochs)
        self.lr, self.ngd_lr, self.seed = float(lr), float(ngd_lr), int(seed)
        self.min_noise, self.min_samples = float(min_noise), int(min_samples)
        self.target_transform = str(target_transform)
        self.progress = bool(progress)
        self._model = None
        self._info = {}

    def _config(self):
        return {"num_inducing": self.num_inducing, "batch_size": self.batch_size, "epochs": self.epochs,
                "lr": self.lr, "ngd_lr": self.ngd_lr, "seed": self.seed, "min_noise": self.min_noise,
                "min_samples": self.min_samples, "target_transform": self.target_transform}

    def _build(self, inducing):
        likelihood = gpytorch.likelihoods.GaussianLikelihood(
            noise_constraint=gpytorch.constraints.GreaterThan(self.min_noise)).to(_DTYPE)
        model = _SvgpModel(inducing, _built_kernel(self.kernel, inducing.shape[1])).to(_DTYPE)
        return model, likelihood

    @staticmethod
    def _settings():
        from contextlib import ExitStack

        stack = ExitStack()
        stack.enter_context(gpytorch.settings.max_cholesky_size(10**6))  # M x M solves stay Cholesky
        stack.enter_context(gpytorch.settings.cholesky_jitter(double_value=1e-8))
        return stack

    def fit(self, X, y):
        """Standardise and maximise the ELBO by minibatch NGD + Adam. Returns ``self``."""
        t0 = time.perf_counter()
        X = _check_X(X)
        y = _check_y(y, X.shape[0])
        n, d = X.shape
        if n < self.min_samples:
            raise ValueError(f"SVGP needs at least min_samples={self.min_samples} training samples, got {n}")
        z = transform_target(y, self.target_transform)
        z_std = float(z.std())
        if not z_std > 1e-12 * max(1.0, abs(float(z.mean()))):
            raise ValueError(f"y is constant (all {n} values = {y[0]!r}); a GP cannot be fitted to a constant target")
        x_std = X.std(axis=0)
        self._x_mean, self._x_std = X.mean(axis=0), np.where(x_std > 0, x_std, 1.0)
        self._y_mean, self._y_std = float(z.mean()), z_std
        self._d = d
        Xs = torch.as_tensor((X - self._x_mean) / self._x_std, dtype=_DTYPE)
        ys = torch.as_tensor((z - self._y_mean) / self._y_std, dtype=_DTYPE)
        gen = torch.Generator().manual_seed(self.seed)
        m = min(self.num_inducing, n)
        inducing = Xs[torch.randperm(n, generator=gen)[:m]].clone()
        model, likelihood = self._build(inducing)
        _start_hypers(model.covar_module, 1.0, math.sqrt(d))
        likelihood.noise = max(0.1, 10 * self.min_noise)
        model.train()
        likelihood.train()
        ngd = gpytorch.optim.NGD(model.variational_parameters(), num_data=n, lr=self.ngd_lr)
        adam = torch.optim.Adam([*model.hyperparameters(), *likelihood.parameters()], lr=self.lr)
        elbo = gpytorch.mlls.VariationalELBO(likelihood, model, num_data=n)
        batch = min(self.batch_size, n)
        steps = 0
        epoch_elbo = previous_elbo = float("nan")
        epochs = range(self.epochs)
        if self.progress:
            from tqdm.auto import tqdm

            epochs = tqdm(epochs, desc="svgp", unit="epoch")
        # GPyTorch initialises the variational distribution with torch's global RNG: seed a fork of it
        with self._settings(), torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            for _ in epochs:
                order = torch.randperm(n, generator=gen)
                total = 0.0
                for i in range(0, n, batch):
                    idx = order[i:i + batch]
                    ngd.zero_grad()
                    adam.zero_grad()
                    loss = -elbo(model(Xs[idx]), ys[idx])
                    loss.backward()
                    ngd.step()
                    adam.step()
                    total += float(loss.detach()) * idx.shape[0]
                    steps += 1
                previous_elbo, epoch_elbo = epoch_elbo, -total / n
                if not math.isfinite(epoch_elbo):
                    raise RuntimeError(f"SVGP: the ELBO became non-finite after {steps} steps; lower lr / ngd_lr")
        model.eval()
        likelihood.eval()
        self._model, self._likelihood = model, likelihood
        self._info = self._hyper_info()
        self._info.update(elbo_per_sample=epoch_elbo, elbo_last_change=epoch_elbo - previous_elbo,
                          n_train=n, n_features=d, num_inducing=m, steps=steps,
                          fit_seconds=time.perf_counter() - t0, target_transform=self.target_transform)
        return self

    def _noise(self):
        return float(self._likelihood.noise.detach().reshape(()))

    def _hyper_info(self):
        return {**_kernel_info(self.kernel, self._model.covar_module), "noise": self._noise()}

    def _require_fitted(self):
        if self._model is None:
            raise RuntimeError("SvgpRegressor is not fitted: call fit(X, y) or from_state(state) first")

    @torch.no_grad()
    def latent(self, X):
        """Approximate posterior mean and variance of the latent ``f`` in standardised target units."""
        self._require_fitted()
        X = _check_X(X)
        if X.shape[1] != self._d:
            raise ValueError(f"X has {X.shape[1]} features, the regressor was fitted on {self._d}")
        Xs = torch.as_tensor((X - self._x_mean) / self._x_std, dtype=_DTYPE)
        mean, var = np.empty(X.shape[0]), np.empty(X.shape[0])
        with self._settings():
            for i in range(0, X.shape[0], _PREDICT_CHUNK):
                post = self._model(Xs[i:i + _PREDICT_CHUNK])
                mean[i:i + _PREDICT_CHUNK] = post.mean.numpy()
                var[i:i + _PREDICT_CHUNK] = post.variance.numpy()
        return mean, var

    def predict(self, X) -> Prediction:
        """Approximate posterior predictive distribution in target units (see :class:`Prediction`)."""
        mean_s, var_s = self.latent(X)
        scale2 = self._y_std ** 2
        return predictive_distribution(mean_s * self._y_std + self._y_mean, np.maximum(var_s, 0.0) * scale2,
                                       self._noise() * scale2, self.target_transform)

    def info(self) -> dict:
        """Scalars to log: kernel, outputscale, lengthscale, noise (standardised units), elbo_per_sample
        (last epoch's mean minibatch ELBO), elbo_last_change (its change over the last epoch; NaN after
        one epoch), n_train, n_features, num_inducing, steps, fit_seconds.

        The SVGP runs a fixed budget of ``epochs`` with no stopping test, so it reports no ``converged``
        flag: ``elbo_last_change`` shows whether the ELBO was still moving."""
        self._require_fitted()
        return dict(self._info)

    def get_state(self) -> dict:
        """Plain values and arrays: config, kernel, the model's and likelihood's parameters (inducing
        inputs and variational parameters included) and the standardisation; no training data."""
        self._require_fitted()
        return {
            "class": f"{type(self).__module__}.{type(self).__qualname__}",
            "config": self._config(),
            "kernel": {"class": f"{type(self.kernel).__module__}.{type(self.kernel).__qualname__}",
                       "config": dict(self.kernel.get_config())},
            "params": {k: v.detach().numpy().copy() for k, v in self._model.state_dict().items()},
            "likelihood": {k: v.detach().numpy().copy() for k, v in self._likelihood.state_dict().items()},
            "x_mean": self._x_mean.copy(), "x_std": self._x_std.copy(),
            "y_mean": self._y_mean, "y_std": self._y_std,
            "info": dict(self._info),
        }

    @classmethod
    def from_state(cls, state: dict) -> "SvgpRegressor":
        """Rebuild a fitted SVGP from :meth:`get_state`."""
        try:
            kernel_cls = resolve_class(state["kernel"]["class"], "kernel", "build")
            self = cls(kernel=kernel_cls(**state["kernel"]["config"]), **state["config"])
            params = {k: torch.as_tensor(np.asarray(v), dtype=_DTYPE) for k, v in state["params"].items()}
            lik = {k: torch.as_tensor(np.asarray(v), dtype=_DTYPE) for k, v in state["likelihood"].items()}
            self._x_mean = np.asarray(state["x_mean"], dtype=np.float64)
            self._x_std = np.asarray(state["x_std"], dtype=np.float64)
            self._y_mean, self._y_std = float(state["y_mean"]), float(state["y_std"])
            inducing = params["variational_strategy.inducing_points"]
            info = dict(state.get("info", {}))
        except KeyError as e:
            raise ValueError(f"SVGP state lacks the field {e.args[0]!r}") from None
        self._d = int(inducing.shape[1])
        model, likelihood = self._build(torch.zeros_like(inducing))
        model.load_state_dict(params)
        likelihood.load_state_dict(lik)
        model.eval()
        likelihood.eval()
        self._model, self._likelihood = model, likelihood
        self._info = info or self._hyper_info()
        return self


@dataclass
class SvgpConfig:
    _target_: str = "tcp.stages.regressor.SvgpRegressor"
    kernel: Any = None
    num_inducing: int = 512
    batch_size: int = 1024
    epochs: int = 20
    lr: float = 0.01
    ngd_lr: float = 0.1
    seed: int = 0
    min_noise: float = 1e-4
    min_samples: int = 3
    target_transform: str = "none"
    progress: bool = False


def stage_specs():
    return [
        StageSpec("regressor", "exact_gp", ExactGPConfig,
                  "exact GP (GPyTorch, float64, Cholesky), hyperparameters by maximum marginal likelihood"),
        StageSpec("regressor", "svgp", SvgpConfig,
                  "sparse variational GP (GPyTorch, learned inducing points, minibatch NGD + Adam)"),
        StageSpec("kernel", "rbf", RbfKernelConfig, "squared exponential with output scale (eq. 3.21)"),
        StageSpec("kernel", "matern12", Matern12KernelConfig, "Matern 1/2 (exponential) with output scale"),
        StageSpec("kernel", "matern32", Matern32KernelConfig, "Matern 3/2 with output scale"),
        StageSpec("kernel", "matern52", Matern52KernelConfig, "Matern 5/2 with output scale"),
        StageSpec("kernel", "rq", RationalQuadraticKernelConfig, "rational quadratic with output scale"),
    ]
