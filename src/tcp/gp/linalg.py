"""Dense linear algebra of the exact GP: Cholesky factors, solves and inverses (LAPACK/BLAS via SciPy).

The in-place and triangle-only helpers (:func:`_cholesky_in_place`, :func:`_inverse_from_cholesky`, ...)
serve the fit's log marginal likelihood and its gradient; :func:`cholesky_with_jitter` factors a
training covariance with escalating jitter (:data:`JITTERS`); :func:`_inverse_lower` and
:func:`_lower_times` serve the cached-posterior prediction path. Float64 torch tensors and numpy arrays.
"""

from __future__ import annotations

import math

import numpy as np
import torch


def _cholesky_in_place(K: torch.Tensor, clean: bool = True) -> tuple[torch.Tensor, bool]:
    """Lower Cholesky factor of a symmetric, C-contiguous ``K``, computed in ``K``'s memory by LAPACK
    ``potrf`` through SciPy (OpenBLAS), zeros above the diagonal. Returns ``(L, ok)``; ``ok`` is False
    where ``K`` is not positive definite (``L`` is then meaningless).

    Only ``K``'s lower triangle is read. With ``clean=False`` the strict upper triangle is neither read nor
    written (it keeps whatever it held, and need not have been filled): a pass over half the matrix
    fewer, for callers that read only the lower triangle afterwards.

    A C-ordered symmetric matrix is its own Fortran-ordered transpose, so the upper factor LAPACK writes
    in Fortran order reads as the lower factor in C order: no copy. Measured at n = 2300 on an AMD EPYC:
    114 ms, against 148 ms for ``torch.linalg.cholesky_ex`` (MKL), which also allocates the factor."""
    from scipy.linalg import lapack  # deferred: scipy is heavy to import

    if not K.is_contiguous():
        raise ValueError("_cholesky_in_place needs a C-contiguous matrix")
    U, info = lapack.dpotrf(K.numpy().T, lower=0, overwrite_a=1, clean=int(bool(clean)))
    if not np.shares_memory(U, K.numpy()):  # SciPy copied after all: keep the factor it returned
        return torch.from_numpy(np.ascontiguousarray(U.T)), info == 0
    return K, info == 0


def _cholesky_solve_vector(L: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``(L L^T)^{-1} y`` for a C-contiguous lower factor, by LAPACK ``potrs`` (SciPy): 7 ms at
    n = 2300 against 31 ms for ``torch.cholesky_solve`` (MKL) on an AMD EPYC."""
    from scipy.linalg import lapack  # deferred: scipy is heavy to import

    x, info = lapack.dpotrs(L.numpy().T, y.detach().numpy(), lower=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"potrs failed (info={info})")
    return torch.from_numpy(x)


def _inverse_from_cholesky(L: torch.Tensor, overwrite: bool = False) -> torch.Tensor:
    """One triangle of ``(L L^T)^{-1}`` for a lower Cholesky factor ``L`` (zeros above its diagonal), by
    LAPACK ``potri`` through SciPy (OpenBLAS), with zeros in the other triangle.

    ``torch.cholesky_inverse`` (MKL) computes the same numbers in 2.3x the time on an AMD EPYC (0.53 s
    against 0.23 s at n = 2300, measured): MKL's fast code paths are Intel-only, and this is the largest
    cost of an L-BFGS evaluation. Which triangle comes back depends on ``L``'s memory order; callers
    read that triangle only (the fit's gradient, :class:`tcp.gp.lml._IsotropicLML`) or expand it
    (:func:`_symmetric_from_triangle`).

    With ``overwrite=True`` (``L`` C- or Fortran-contiguous) the triangle is computed in ``L``'s own memory,
    no copy: the factor is lost, and the other triangle is neither read nor written (it keeps what it held,
    which need not be zeros)."""
    from scipy.linalg import lapack  # deferred: scipy is heavy to import

    Ln = L.detach().numpy()
    ow = int(bool(overwrite))
    if Ln.flags.f_contiguous:
        inv, info = lapack.dpotri(Ln, lower=1, overwrite_c=ow)
    else:  # C-ordered lower factor = Fortran-ordered upper factor of the same matrix
        inv, info = lapack.dpotri(np.ascontiguousarray(Ln).T, lower=0, overwrite_c=ow)
    if overwrite and not np.shares_memory(inv, Ln):
        raise RuntimeError("potri copied a factor it was asked to invert in place")
    if info != 0:
        raise np.linalg.LinAlgError(f"the Cholesky factor is singular (potri info={info})")
    return torch.from_numpy(inv)


def _symmetric_from_triangle(T: torch.Tensor) -> torch.Tensor:
    """The full symmetric matrix whose one triangle is ``T`` (zeros in the other)."""
    A = T + T.mT
    A.diagonal().sub_(T.diagonal())
    return A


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


_TRMV_MAX = 4
"""Up to this many test points, ``L^{-1} K_*^T`` is one BLAS ``trmv`` per point (measured faster than
one ``trmm`` for 2 points at n = 2300)."""


def _inverse_lower(L: np.ndarray) -> np.ndarray:
    """``L^{-1}`` of a lower Cholesky factor, Fortran-ordered, by LAPACK ``trtri`` (in place where ``L``
    is Fortran-ordered already). Only the lower triangle is meaningful."""
    from scipy.linalg import lapack  # deferred: scipy is heavy to import

    inv, info = lapack.dtrtri(np.asfortranarray(L), lower=1, overwrite_c=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"the Cholesky factor is singular (trtri info={info})")
    return inv


def _lower_times(Linv: np.ndarray, Ks: np.ndarray) -> np.ndarray:
    """``Linv @ Ks.T`` for a lower-triangular, Fortran-ordered ``Linv`` (n, n) and ``Ks`` (m, n): (n, m)."""
    from scipy.linalg import blas  # deferred: scipy is heavy to import

    if Ks.shape[0] == 1:
        return blas.dtrmv(Linv, Ks[0], lower=1)[:, None]
    if Ks.shape[0] <= _TRMV_MAX:
        return np.stack([blas.dtrmv(Linv, row, lower=1) for row in Ks], axis=1)
    return blas.dtrmm(1.0, Linv, Ks.T, lower=1)
