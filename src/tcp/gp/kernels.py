"""GP covariance kernels (stage kind ``kernel``, Hydra group ``regressor/kernel``) and their configs.

A kernel is a :class:`ScaledKernel`: a stationary GPyTorch base kernel times an output scale, with the
same function in numpy/torch (:meth:`ScaledKernel.formula`, :meth:`ScaledKernel.formula_grad`) for the
fit's analytic gradient and the numpy prediction path. The config dataclasses (``RbfKernelConfig``, ...)
live beside the classes they build; :func:`tcp.stages.regressor.stage_specs` registers them. A regressor with
``speed_input=True`` wraps the configured kernel's base kernel in :class:`SpeedProductKernel` (texture times
speed, flat in speed past the training speeds; :func:`_built_kernel`), and its prior mean is
:class:`SpeedTrendMean` (a slope in speed, :func:`_speed_mean`). Also here:
the helpers every GP regressor uses on a built ``ScaleKernel`` (:func:`_built_kernel`,
:func:`_start_hypers`, :func:`_kernel_info`) and the float64 dtype of every GP tensor (``_DTYPE``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import gpytorch
import numpy as np
import torch

from tcp.core.protocols import missing_members

_DTYPE = torch.float64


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


class Kernel(Protocol):
    """The contract of a ``kernel`` stage (checked at registration: :func:`tcp.core.plugins.check_stage_class`).

    ``build(d)`` returns a fresh float64 GPyTorch kernel for ``d`` input features (``ValueError`` for
    ``d < 1``); ``get_config()`` the plain values that rebuild the stage (``type(k)(**k.get_config())``);
    ``name`` is what a fit's report calls it. That is all GPyTorch needs to compute every kernel matrix. The
    exact GP's fast paths (training distances computed once, an analytic gradient, numpy prediction) are
    those of a :class:`ScaledKernel` (a subclass that gives its ``formula``): the GP asks the kernel's type,
    not its attributes.
    """

    name: str

    def build(self, d: int) -> gpytorch.kernels.Kernel: ...

    def get_config(self) -> dict: ...


def check_kernel(kernel) -> None:
    """``ValueError`` where ``kernel`` (given to a regressor's constructor) does not meet :class:`Kernel`."""
    missing = missing_members(kernel, Kernel)
    if missing:
        raise ValueError(
            f"kernel must be a kernel object with build(d) (e.g. RbfKernel()), got {kernel!r}: {'; '.join(missing)}"
        )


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
        if self.ard or not self.has_formula_grad():
            return None
        with torch.no_grad():
            sq = (Xs * Xs).sum(1)
            d2 = sq[:, None] + sq[None, :] - 2.0 * (Xs @ Xs.T)
            d2.clamp_(min=0.0)
            d2.fill_diagonal_(0.0)
        return {"d2": d2, "d": d2.sqrt() if self.uses_r else None}

    def has_formula_grad(self) -> bool:
        """Whether :meth:`formula` and :meth:`formula_grad` evaluate on torch tensors: what the fit's blocked
        analytic paths need (:class:`tcp.gp.lml._IsotropicLML`, :class:`tcp.gp.speed_lml._SpeedProductLML`)."""
        try:
            one = torch.ones(1, dtype=_DTYPE)
            shape = {k: 1.0 for k in self.shape_params(self.base(1))}
            self.formula_grad(one, one, self.formula(one, one, **shape), **shape)
        except NotImplementedError:
            return False
        return True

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


def _dense(k):
    """A kernel ``forward``'s output as a dense tensor (GPyTorch may return a linear operator)."""
    return k.to_dense() if hasattr(k, "to_dense") else k


SLOPE_FLOOR = 0.01
"""The least speed slope ``a`` (:class:`SpeedTrendMean`; target standard deviations per standard deviation of
the training speeds) a speed-aware GP may fit. A floor above zero makes "the cost rises with speed past the
fastest training window" hold by construction (the kernel is flat in speed there, see
:class:`SpeedProductKernel`); it is the prior that vibration grows with speed (the issue's premise, and
what BorealTC's wheel speeds show, README "On real IMU data"). At 0.01 it binds only where the data show
almost no speed effect: 1.25 times the fastest speed then adds about a hundredth of a target sd."""


class SpeedTrendMean(gpytorch.means.Mean):
    """The prior mean of a speed-aware GP: ``m(x) = a u``, ``u`` the last input column (the standardised
    window speed) and ``a >= SLOPE_FLOOR`` the *speed slope*, a hyperparameter fitted with the kernel's.

    With the targets standardised, ``u = 0`` at the mean training speed is where ``m`` is 0; past the
    training speeds :class:`SpeedProductKernel` no longer varies in speed, so the predicted mean there is
    the prediction at the fastest (slowest) training speed plus ``a`` times the extra standardised speed:
    it rises with speed by construction."""

    def __init__(self):
        super().__init__()
        self.register_parameter("raw_slope", torch.nn.Parameter(torch.zeros(1, dtype=_DTYPE)))
        self.register_constraint("raw_slope", gpytorch.constraints.GreaterThan(SLOPE_FLOOR))

    @property
    def slope(self) -> torch.Tensor:
        return self.raw_slope_constraint.transform(self.raw_slope)

    @slope.setter
    def slope(self, value) -> None:
        # at least a hair above the floor: the constraint's inverse is -inf at the floor itself
        value = torch.as_tensor(value, dtype=self.raw_slope.dtype).reshape(self.raw_slope.shape)
        value = torch.clamp(value, min=SLOPE_FLOOR * (1.0 + 1e-6))
        self.initialize(raw_slope=self.raw_slope_constraint.inverse_transform(value))

    def forward(self, x):
        return self.slope.reshape(()) * x[..., -1]


def _speed_mean(speed_input: bool):
    """The prior mean module of a GP: :class:`SpeedTrendMean` with ``speed_input``, else zero (the targets
    are standardised, so their mean is 0 by construction)."""
    return (SpeedTrendMean() if speed_input else gpytorch.means.ZeroMean()).to(_DTYPE)


class SpeedProductKernel(gpytorch.kernels.Kernel):
    """The base kernel of a speed-aware GP (``speed_input=True``): texture times speed, flat in speed past
    the training speeds.

    ``k(x, x') = k_tex(t, t') k_v(u, u')``, wrapped in the regressor's ``ScaleKernel`` (``sigma^2``), where
    ``t`` is every input column but the last (the texture features, in the configured kernel's own isotropic
    or ARD form) and ``u`` the last: the window speed (m/s), standardised on the training set like every
    column. The prior mean is :class:`SpeedTrendMean`'s ``a u``.

    ``k_v(u, u') = rho(c(u) - c(u')) + [rho(h - h') - rho(h) rho(h')] + [rho(l - l') - rho(l) rho(l')]``
    with ``rho(r) = exp(-r^2 / (2 l_v^2))`` (``l_v``, the *speed length scale*), ``c(u)`` the speed clamped
    to the training range ``[u_lo, u_hi]`` (:attr:`speed_range`), ``h = max(u - u_hi, 0)`` and
    ``l = max(u_lo - u, 0)`` the distances past it. Inside the training range ``k_v`` is the RBF in speed
    (the texture's cost may bend with speed there, as the data say). Past it, the first term is the value at
    the edge; each bracket is the covariance a stationary RBF process has left once its value at the edge is
    known (zero at the edge and on every training window, up to twice the prior variance far away). So:

    - the predicted mean past the fastest training speed is the edge's prediction plus the mean's ``a``
      times the extra speed, and rises by construction (``a >= SLOPE_FLOOR``). A stationary kernel alone
      would fall back to the mean there, and with few fast windows it did: on ``data=sim_speed`` three
      quarters of the uniform class's rows turned down past the training maximum (README, "The cost at a
      planned speed");
    - the predictive variance grows past the edge as the stationary kernel says it should;
    - the fit and every prediction inside the training range are those of ``k_tex * RBF(u)`` with mean
      ``a u``: the brackets vanish on the training windows.

    The product lets the roughness scale with speed inside the training range (a sum ``k_tex + k_v`` would
    add the same speed effect to every texture). Past it, the rise ``a`` is the same for every texture, in
    the units of the fitted target: with ``target_transform="log"`` that is a rise in proportion to the cost.

    Speed, not log speed: tried on ``y = r(x) (0.5 + v)`` with ``v`` in 0.1-0.4 m/s, log speed made the
    effect flat in ``u`` at the slow end (``dy / d log v = v r``), where small fit errors turned the
    predicted mean down (the exact GP and the SVGP, 3 of 3 seeds); in speed itself the mean rose
    everywhere and fitted the data 2x closer.

    Parameters
    ----------
    texture : gpytorch.kernels.Kernel
        The configured kernel's base kernel for the ``d - 1`` texture columns.
    """

    speed_range: torch.Tensor  # a buffer (register_buffer), declared for the type checker

    def __init__(self, texture: gpytorch.kernels.Kernel):
        super().__init__()
        self.texture = texture
        self.speed = gpytorch.kernels.RBFKernel()
        # [u_lo, u_hi], the standardised training speeds' range (set_training_speeds); saved with the state
        self.register_buffer("speed_range", torch.tensor([-math.inf, math.inf], dtype=_DTYPE))

    def set_training_speeds(self, u: torch.Tensor) -> None:
        """Take the training range ``[min u, max u]`` from the standardised training speeds ``u``."""
        u = torch.as_tensor(u, dtype=_DTYPE).reshape(-1)
        if u.numel() == 0:
            raise ValueError("a speed-aware kernel needs at least one training speed")
        self.speed_range = torch.stack([u.min(), u.max()]).to(self.speed_range)

    def _rho(self, r: torch.Tensor) -> torch.Tensor:
        return torch.exp(-0.5 * (r / self.speed.lengthscale.reshape(())) ** 2)

    def _past(self, r1, r2, diag):
        """``rho(r - r') - rho(r) rho(r')`` for distances past one edge (zero where either is 0), or None where
        no row of ``r1`` or no row of ``r2`` is past it (every training block)."""
        if not (bool((r1 > 0).any()) and bool((r2 > 0).any())):
            return None
        ks = _dense(self.speed.forward(r1, r2, diag=diag))
        p1, p2 = self._rho(r1), self._rho(r2)
        return ks - ((p1 * p2).squeeze(-1) if diag else p1 @ p2.transpose(-1, -2))

    def forward(self, x1, x2, diag=False, last_dim_is_batch=False, **params):
        if last_dim_is_batch:
            raise NotImplementedError("SpeedProductKernel does not support last_dim_is_batch")
        lo, hi = self.speed_range[0], self.speed_range[1]
        u1, u2 = x1[..., -1:], x2[..., -1:]
        kt = _dense(self.texture.forward(x1[..., :-1], x2[..., :-1], diag=diag))
        ks = _dense(self.speed.forward(torch.clamp(u1, lo, hi), torch.clamp(u2, lo, hi), diag=diag))
        for r1, r2 in (
            ((u1 - hi).clamp_min(0), (u2 - hi).clamp_min(0)),
            ((lo - u1).clamp_min(0), (lo - u2).clamp_min(0)),
        ):
            past = self._past(r1, r2, diag)
            if past is not None:
                ks = ks + past
        return kt * ks


def _built_kernel(kernel, d: int, speed_input: bool = False, speeds: torch.Tensor | None = None):
    """``kernel.build(d)``, checked: a GPyTorch ``ScaleKernel`` (the output scale is a hyperparameter
    every tcp GP fits and logs), with a clear error naming the kernel otherwise. With ``speed_input`` the
    last of the ``d`` columns is the (standardised) speed: ``ScaleKernel(SpeedProductKernel(base))``
    with ``base`` the kernel's base kernel built for the ``d - 1`` texture columns, and ``speeds`` (the
    standardised training speeds, where given) its training range."""
    if speed_input and int(d) < 2:
        raise ValueError(f"speed_input=True needs at least one texture feature before the speed column, got d={d}")
    ck = kernel.build(d - 1 if speed_input else d)
    if not isinstance(ck, gpytorch.kernels.ScaleKernel):
        raise ValueError(
            f"kernel {kernel!r}: build(d) must return a gpytorch.kernels.ScaleKernel (wrap the base kernel "
            f"in one), got {type(ck).__name__}"
        )
    if speed_input:
        ck = gpytorch.kernels.ScaleKernel(SpeedProductKernel(ck.base_kernel)).to(_DTYPE)
        if speeds is not None:
            ck.base_kernel.set_training_speeds(speeds)
    return ck


def _speed_start(Xs: torch.Tensor, ys: torch.Tensor) -> dict:
    """Data-driven starts of the speed hyperparameters from standardised inputs (the last column the
    standardised speed ``u``) and targets.

    ``speed_lengthscale``: the training range of ``u`` (at least 1): the RBF in speed then correlates the
    slowest and the fastest window at ``exp(-1/2)``: a start smooth in speed, which the fit shortens where
    the data curve (the SVGP's few Adam steps move it little, so a local start would stay local).
    ``slope`` (:class:`SpeedTrendMean`'s ``a``): the least-squares slope of the targets on ``u``, at least
    :data:`SLOPE_FLOOR` (both standardised, so it is their correlation).

    Returns
    -------
    dict
        ``speed_lengthscale`` and ``slope`` (floats, standardised units).
    """
    u = Xs[:, -1]
    span = float(u.max() - u.min()) if u.numel() else 0.0
    slope = 0.0
    if u.numel() >= 2 and float(u.var()) > 0:
        uc = u - u.mean()
        slope = float((uc * (ys - ys.mean())).sum() / (uc * uc).sum())
    return {"speed_lengthscale": max(span, 1.0), "slope": max(slope, SLOPE_FLOOR)}


def _start_hypers(covar_module, outputscale: float, lengthscale: float, speed_lengthscale: float | None = None) -> None:
    """Set the output scale, and the length scale(s) where the base kernel has one (a plugin's base
    kernel may not: e.g. a linear kernel); on a :class:`SpeedProductKernel` the texture kernel's length
    scale(s), and ``speed_lengthscale`` where given."""
    covar_module.outputscale = outputscale
    base = covar_module.base_kernel
    if isinstance(base, SpeedProductKernel):
        if speed_lengthscale is not None:
            base.speed.lengthscale = torch.full_like(base.speed.lengthscale, speed_lengthscale)
        base = base.texture
    if getattr(base, "has_lengthscale", False):
        base.lengthscale = torch.full_like(base.lengthscale, lengthscale)


@torch.no_grad()
def _kernel_info(kernel, covar_module) -> dict:
    """kernel (name), outputscale, lengthscale (mean over dimensions; where the base kernel has one) and
    rq_alpha (rational quadratic) of a fitted ``ScaleKernel``; on a :class:`SpeedProductKernel` the texture
    kernel's, and speed_lengthscale (``l_v``, standardised speed units)."""
    base = covar_module.base_kernel
    out = {"kernel": kernel.name, "outputscale": float(covar_module.outputscale)}
    if isinstance(base, SpeedProductKernel):
        out["speed_lengthscale"] = float(base.speed.lengthscale.reshape(()))
        base = base.texture
    if getattr(base, "has_lengthscale", False):
        out["lengthscale"] = float(base.lengthscale.mean())
    if hasattr(base, "alpha"):
        out["rq_alpha"] = float(base.alpha.reshape(()))
    return out


@dataclass
class RbfKernelConfig:
    _target_: str = "tcp.gp.kernels.RbfKernel"
    ard: bool = False


@dataclass
class Matern12KernelConfig:
    _target_: str = "tcp.gp.kernels.Matern12Kernel"
    ard: bool = False


@dataclass
class Matern32KernelConfig:
    _target_: str = "tcp.gp.kernels.Matern32Kernel"
    ard: bool = False


@dataclass
class Matern52KernelConfig:
    _target_: str = "tcp.gp.kernels.Matern52Kernel"
    ard: bool = False


@dataclass
class RationalQuadraticKernelConfig:
    _target_: str = "tcp.gp.kernels.RationalQuadraticKernel"
    ard: bool = False
