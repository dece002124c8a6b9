"""The speed-aware exact GP's log marginal likelihood with its analytic gradient, on the blocked path.

On the training rows the speed-aware kernel (:class:`~tcp.gp.kernels.SpeedProductKernel`) is a plain
product: every training speed lies in the training range, so the clamp does nothing and the edge brackets
vanish, and ``K = s^2 rho_tex(t, t') exp(-(u - u')^2 / (2 l_v^2)) + sigma_n^2 I`` with the prior mean
``a u`` (:class:`~tcp.gp.kernels.SpeedTrendMean`). :class:`_SpeedProductLML` evaluates that LML and its
gradient in every hyperparameter in closed form, block by block over the lower triangle, in the work
buffers and with the LAPACK calls of :class:`tcp.gp.lml._IsotropicLML` (whose notes apply): the texture
kernel isotropic (training distances computed once per fit) or ARD (scaled inputs once per evaluation),
its shape parameters, the speed length scale, the output scale, the noise and, through the residual
``y - a u``, the mean's slope. :func:`speed_train_data` prepares a fit's fixed arrays (None where the
kernel has no torch formula, :meth:`~tcp.gp.kernels.ScaledKernel.has_formula_grad`); :func:`speed_lml`
is the LML of a model at its current hyperparameters. :class:`tcp.gp.exact.ExactGPRegressor` uses both.
"""

from __future__ import annotations

import math

import torch

from tcp.gp.kernels import _DTYPE, ScaledKernel, SpeedProductKernel
from tcp.gp.linalg import _cholesky_in_place, _inverse_from_cholesky
from tcp.gp.lml import _gaussian_lml, _one_torch_thread, _row_blocks

_TINY = 1e-300
"""Where an ARD block's ``r2`` is 0 (the diagonal, duplicated rows) its ``d rho / d log lambda`` is 0 too,
and so is each dimension's ``(t_k - t'_k)^2``: dividing by ``max(r2, _TINY)`` gives the 0 the limit has."""


def speed_train_data(kernel, covar_module, Xs: torch.Tensor) -> dict | None:
    """The fixed arrays of a speed-aware fit on the blocked path, or None where it does not apply (then
    GPyTorch computes every kernel matrix and :class:`~tcp.gp.lml._GaussianLML` differentiates in it).

    Parameters
    ----------
    kernel : ScaledKernel
        The configured texture kernel (isotropic or ARD) with its torch ``formula`` and ``formula_grad``.
    covar_module : gpytorch.kernels.ScaleKernel
        Over a :class:`~tcp.gp.kernels.SpeedProductKernel` whose training range holds every training speed.
    Xs : (n, d) torch.Tensor, float64
        The standardised training inputs, the speed last.

    Returns
    -------
    dict or None
        ``u`` (the speeds), ``n``; isotropic: ``d2`` (and ``d`` where the formula uses it), the texture's
        training distances; ARD: ``T``, the texture columns less their mean (distances do not change).
    """
    base = getattr(covar_module, "base_kernel", None)
    if not (isinstance(kernel, ScaledKernel) and isinstance(base, SpeedProductKernel)):
        return None
    if not kernel.has_formula_grad():
        return None
    u = Xs[:, -1].detach().to(_DTYPE).contiguous()
    lo, hi = (float(v) for v in base.speed_range)
    if not (lo <= float(u.min()) and float(u.max()) <= hi):  # the edge brackets would not vanish
        return None
    texture = Xs[:, :-1].detach().to(_DTYPE)
    data: dict = {"u": u, "n": int(u.shape[0])}
    if kernel.ard:
        data["T"] = (texture - texture.mean(0)).contiguous()
        return data
    distances = kernel.train_distances(texture)
    if distances is None:
        return None
    data.update(distances)
    return data


def speed_lml(kernel, data: dict, model, likelihood, ys: torch.Tensor) -> torch.Tensor:
    """The exact LML of a speed-aware ``model`` (``_GPModel`` with a ``ScaleKernel(SpeedProductKernel)``
    and a :class:`~tcp.gp.kernels.SpeedTrendMean`) at its current hyperparameters, differentiable in all
    of them (:class:`_SpeedProductLML`; ``data`` from :func:`speed_train_data`)."""
    ck = model.covar_module
    base = ck.base_kernel
    shape = kernel.shape_params(base.texture)
    resid = ys - model.mean_module.slope.reshape(()) * data["u"]
    return _SpeedProductLML.apply(
        kernel,
        data,
        resid,
        tuple(shape),
        ck.outputscale.reshape(()),
        base.texture.lengthscale.reshape(-1),
        base.speed.lengthscale.reshape(()),
        likelihood.noise.reshape(()),
        *shape.values(),
    )


def _work(data: dict, name: str) -> torch.Tensor:
    """An n x n float64 work buffer named ``name``, kept in the fit's ``data`` across its evaluations."""
    work = data.setdefault("work", {})
    if name not in work:
        work[name] = torch.empty((data["n"], data["n"]), dtype=_DTYPE)
    return work[name]


class _Geometry:
    """The texture and speed distances of one evaluation, block by block: ``r2`` (and ``r``) of the
    texture at its length scale(s), and the speed's ``(u - u')^2 / l_v^2`` with ``k_v = exp(-that / 2)``.

    Isotropic: from the training distances (``data["d2"]``, ``data["d"]``). ARD: from the centred texture
    columns over their length scales, ``S = T / lambda``, by ``|S_i|^2 + |S_j|^2 - 2 S_i . S_j``."""

    def __init__(self, kernel, data: dict, ell: torch.Tensor, lv: float):
        self.kernel, self.data, self.lv = kernel, data, lv
        self.ard = "T" in data
        if self.ard:
            self.S = data["T"] / ell
            self.sq = (self.S * self.S).sum(1)
        else:
            self.ell = float(ell.reshape(()))

    def texture(self, a: int, b: int):
        """``r2``, ``r`` (or None) of the rows ``a..b-1``, columns ``0..b-1``: fresh ``(b - a, b)`` tensors."""
        if self.ard:
            r2 = torch.mm(self.S[a:b], self.S[:b].T).mul_(-2.0)
            r2.add_(self.sq[a:b, None]).add_(self.sq[None, :b]).clamp_(min=0.0)
            r2[:, a:].diagonal().zero_()
            r = r2.sqrt() if self.kernel.uses_r else None
            return r2, r
        r2 = torch.mul(self.data["d2"][a:b, :b], 1.0 / (self.ell * self.ell))
        r = torch.mul(self.data["d"][a:b, :b], 1.0 / self.ell) if self.kernel.uses_r else None
        return r2, r

    def speed(self, a: int, b: int):
        """``q = (u_i - u_j)^2 / l_v^2`` and ``k_v = exp(-q / 2)`` of the same block."""
        u = self.data["u"]
        q = torch.sub(u[a:b, None], u[None, :b]).mul_(1.0 / self.lv).square_()
        return q, torch.mul(q, -0.5).exp_()


def _symmetric_weights(T: torch.Tensor, alpha: torch.Tensor, a: int, b: int) -> torch.Tensor:
    """Rows ``a..b-1``, columns ``0..b-1`` of ``2 (alpha alpha^T - K^{-1})`` from ``K^{-1}``'s lower triangle
    ``T``, the diagonal square's strict upper triangle zeroed and its diagonal halved: summing it times a
    symmetric matrix over the lower triangle is summing ``alpha alpha^T - K^{-1}`` times it over the whole."""
    W = torch.addr(T[a:b, :b], alpha[a:b], alpha[:b], beta=-2.0, alpha=2.0)
    square = W[:, a:]
    diag = square.diagonal().mul(0.5)
    square.tril_(-1)
    square.diagonal().copy_(diag)
    return W


def _ard_sums(M: torch.Tensor, S: torch.Tensor, a: int, b: int) -> torch.Tensor:
    """``sum_ij M_ij (S_ik - S_jk)^2`` per column ``k`` of ``S`` for a block ``M`` (rows ``a..b-1``, columns
    ``0..b-1``), as ``sum_i S_ik^2 M_i. + sum_j S_jk^2 M_.j - 2 sum_i S_ik (M S)_ik``: three products, no
    per-dimension pass over the block."""
    Sa, Sb = S[a:b], S[:b]
    return M.sum(1) @ (Sa * Sa) + M.sum(0) @ (Sb * Sb) - 2.0 * (Sa * (M @ Sb)).sum(0)


class _SpeedProductLML(torch.autograd.Function):
    """Exact LML of ``y - a u`` under ``K = s rho_tex(r) k_v(u, u') + sigma_n^2 I`` (see the module), with the
    analytic gradient ``dL/dtheta = sum(W * dK/dtheta) / 2``, ``W = alpha alpha^T - K^{-1}`` (R&W eq. 5.9):

    - output scale and noise: no pass (``K = s P + sigma_n^2 I``, as in :class:`~tcp.gp.lml._IsotropicLML`);
    - texture length scale and shape parameters: ``s sum(W k_v d rho / d theta) / 2`` from the kernel's
      :meth:`~tcp.gp.kernels.ScaledKernel.formula_grad`; ARD: ``d rho / d log lambda_k = (g / r2)
      (S_ik - S_jk)^2`` with ``g`` its isotropic ``d rho / d log lambda`` (:func:`_ard_sums`);
    - speed length scale: ``d k_v / d log l_v = k_v (u - u')^2 / l_v^2``;
    - the residual: ``dL/dy = -alpha`` (autograd takes it to the mean's slope: ``alpha . u``).

    The forward keeps ``rho_tex``'s lower triangle beside ``K``'s (two n x n buffers across the fit); the
    speed factor and the ARD distances are recomputed in the backward's one pass (cheaper than a third
    buffer's traffic). Inputs after ``resid``: ``shape_names``, then 0-d tensors but the texture length
    scale, a ``(p,)`` tensor (``p = 1`` isotropic), then the shape parameters in ``shape_names``' order.
    """

    @staticmethod
    def forward(ctx, kernel, data, resid, shape_names, outputscale, lengthscale, speed_lengthscale, noise, *shape):
        s, sn, lv = float(outputscale), float(noise), float(speed_lengthscale)
        ell = lengthscale.detach().to(_DTYPE).reshape(-1)
        sh = {k: float(v) for k, v in zip(shape_names, shape)}
        n = resid.shape[0]
        K, R = _work(data, "K"), _work(data, "rho")
        blocks = _row_blocks(n)
        geo = _Geometry(kernel, data, ell, lv)
        with _one_torch_thread():
            for a, b in blocks:
                r2, r = geo.texture(a, b)
                rho = kernel.formula(r2, r, **sh)
                R[a:b, :b].copy_(rho)  # kept for the backward: potrf overwrites K
                _, kv = geo.speed(a, b)
                torch.mul(rho, kv, out=K[a:b, :b]).mul_(s)
        K.diagonal().add_(sn)
        L, ok = _cholesky_in_place(K, clean=False)
        ctx.meta = (kernel, data, shape_names, s, ell, lv, sn, sh, blocks, geo)
        if not ok:
            ctx.failed = True
            return resid.new_tensor(-math.inf)
        ctx.failed = False
        return _gaussian_lml(ctx, L, resid.detach())

    @staticmethod
    def backward(ctx, grad):
        if ctx.failed:
            raise RuntimeError("the training covariance is not positive definite at these hyperparameters")
        kernel, data, shape_names, s, ell, lv, sn, sh, blocks, geo = ctx.meta
        L, alpha, y_alpha = ctx.saved_tensors
        n = alpha.shape[0]
        T = L.detach()
        _inverse_from_cholesky(T, overwrite=True)  # T's lower triangle is now K^{-1}'s
        alpha_alpha, trace = torch.dot(alpha, alpha), torch.diagonal(T).sum()
        g_noise = 0.5 * (alpha_alpha - trace)
        g_s = 0.5 * (y_alpha - sn * alpha_alpha - n + sn * trace) / s  # as _IsotropicLML's
        sums, g_speed, g_ard = _backward_sums(kernel, data, T, alpha, sh, shape_names, blocks, geo)
        if geo.ard:
            g_ell = 0.5 * s * g_ard / ell
        else:
            g_ell = (0.5 * s * sums["log_lengthscale"] / ell).reshape(ell.shape)
        g_lv = 0.5 * s * g_speed / lv
        g_shape = [grad * 0.5 * s * sums[k] for k in shape_names]
        d_resid = alpha.mul(-grad) if ctx.needs_input_grad[2] else None
        return (None, None, d_resid, None, grad * g_s, grad * g_ell, grad * g_lv, grad * g_noise, *g_shape)


def _backward_sums(kernel, data, T, alpha, sh, shape_names, blocks, geo):
    """The backward's one pass over the blocks: with ``W = alpha alpha^T - K^{-1}`` summed over the whole
    matrix (the lower triangle of :func:`_symmetric_weights`), ``sum(W k_v d rho / d name)`` per formula
    gradient (``log_lengthscale``, isotropic, and the shape parameters), ``sum(W k_v rho q)`` (the speed
    length scale's) and, ARD, the per-dimension sums of :func:`_ard_sums`. Each is ``2 / s`` times the
    LML's derivative in the log of its hyperparameter."""
    R = data["work"]["rho"]
    names = [] if geo.ard else ["log_lengthscale"]
    names += list(shape_names)
    sums = {k: torch.zeros((), dtype=_DTYPE) for k in names}
    g_speed = torch.zeros((), dtype=_DTYPE)
    g_ard = torch.zeros(geo.S.shape[1], dtype=_DTYPE) if geo.ard else None
    with _one_torch_thread():
        for a, b in blocks:
            r2, r = geo.texture(a, b)
            rho = R[a:b, :b]
            q, kv = geo.speed(a, b)
            W = _symmetric_weights(T, alpha, a, b).mul_(kv)  # W k_v
            d_rho = kernel.formula_grad(r2, r, rho, **sh)
            w = W.reshape(-1)
            for k in names:
                sums[k] += torch.dot(w, d_rho[k].reshape(-1))
            if geo.ard:
                M = torch.div(d_rho["log_lengthscale"], r2.clamp_(min=_TINY)).mul_(W)
                g_ard += _ard_sums(M, geo.S, a, b)
            g_speed += torch.dot(w, q.mul_(rho).reshape(-1))
    return sums, g_speed, g_ard
