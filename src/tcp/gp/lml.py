"""The exact GP's log marginal likelihood with its analytic gradient, as torch autograd functions.

:class:`_GaussianLML` differentiates ``log N(y | 0, K + s I)`` in a dense kernel matrix ``K`` that GPyTorch
built (any kernel: one without a torch formula, an ARD one). :class:`_IsotropicLML` evaluates an isotropic
kernel with a formula on fixed training distances, block by block over the lower triangle (:func:`_row_blocks`, each block's
temporaries in cache, :func:`_one_torch_thread`), with LAPACK ``potrf``/``potri`` in place in work buffers
kept across the fit's evaluations (:func:`_buffer`); :mod:`tcp.gp.speed_lml` does the same for the
speed-aware kernel. :class:`tcp.gp.exact.ExactGPRegressor` maximises them (:mod:`tcp.gp.optimise`).
"""

from __future__ import annotations

import math
from contextlib import contextmanager

import torch

from tcp.gp.linalg import _cholesky_in_place, _cholesky_solve_vector, _inverse_from_cholesky, _symmetric_from_triangle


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


def _gaussian_lml(ctx, L: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """log N(y; 0, K) from K's Cholesky factor ``L`` (lower triangle), saving L, K^-1 y and y' K^-1 y on ``ctx`` for
    the backward pass of an LML autograd Function."""
    alpha = _cholesky_solve_vector(L, y)
    y_alpha = torch.dot(y, alpha)
    lml = -0.5 * y_alpha - torch.log(torch.diagonal(L)).sum() - 0.5 * y.shape[0] * math.log(2 * math.pi)
    ctx.save_for_backward(L, alpha, y_alpha)
    return lml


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
        return _gaussian_lml(ctx, L, y)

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
