"""An exact GP that learns one labelled sample (or a block of k) at a time: :class:`IncrementalGP`.

A robot that learns while driving labels a window every few hundred milliseconds; refactorising the
training covariance for each one (``O(n^3)``, :meth:`tcp.gp.exact.ExactGPRegressor.from_state`) costs far
more than the update it needs. :class:`IncrementalGP` keeps the hyperparameters and the standardisation
constants of a fitted :class:`~tcp.gp.exact.ExactGPRegressor` frozen and updates the lower Cholesky factor
``L`` of ``K + sigma_n^2 I`` (the standardised training covariance, noise included) in ``O(n^2)`` per
sample, under a data budget: past ``budget`` samples one leaves per sample that arrives (:data:`POLICIES`).

The algebra (``P = K^{-1}``, ``r`` the standardised targets minus the prior mean):

*Appending k samples* (the bordered Cholesky step). With ``K = L L^T``, the cross-covariance ``B`` (n, k) of
the old samples with the new and ``C`` (k, k) that of the new ones, noise included,

    ``[[K, B], [B^T, C]] = [[L, 0], [S^T, L_c]] [[L, 0], [S^T, L_c]]^T``,  ``S = L^{-1} B``,
    ``L_c L_c^T = C - S^T S``

(the Schur complement): one triangular solve with k right-hand sides, ``O(n^2 k)``, and a k x k Cholesky.

*Removing sample j.* Partition ``L = [[L11, 0, 0], [l21^T, l22, 0], [L31, l32, L33]]`` at row j. Deleting row
and column j of ``K`` leaves ``[[L11 L11^T, L11 L31^T], [L31 L11^T, L31 L31^T + L33 L33^T + l32 l32^T]]``, whose
factor is ``[[L11, 0], [L31, L33']]`` with ``L33' L33'^T = L33 L33^T + l32 l32^T``: a rank-1 update of the
trailing block. With ``p = L33^{-1} l32`` that is ``L33 (I + p p^T) L33^T``, and ``I + p p^T = T T^T`` has the
closed-form factor (Gill, Golub, Murray & Saunders 1974, method C1)

    ``T_ii = d_i = sqrt(t_i / t_{i-1})``,  ``T_ij = p_i beta_j`` (i > j),  ``beta_j = p_j / sqrt(t_j t_{j-1})``,
    ``t_i = 1 + sum_{l <= i} p_l^2``,  ``t_0 = 1``,

so column j of ``L33' = L33 T`` is ``d_j L33[:, j] + beta_j u_j`` with ``u_j = sum_{i > j} p_i L33[:, i] =
l32 - sum_{i <= j} p_i L33[:, i]``. The columns are taken in panels of :data:`_PANEL`: for a panel J the new
columns and the next ``u`` are one matrix product, ``[L33[:, J], u] [[D_J - triu(p_J beta_J^T), -p_J],
[beta_J^T, 1]]`` (:func:`_rank1_update_shifted`), which also writes them one row and one column up and left,
where the reduced factor keeps them: ``O(m^2 _PANEL)`` flops for an ``m x m`` trailing block, no Python
loop over columns. Every factor lives in a buffer of ``capacity`` rows whose trailing block past ``n`` is the
identity, so each BLAS call sees one contiguous triangular matrix (a view of the top-left n x n block
would be copied by every SciPy call) and its solution is zero past row n.

*The posterior.* ``w = L^{-1} r`` costs ``O(n)`` per update: an append gives it the rows ``L_c^{-1} (r_c - S^T
w)``; a removal keeps the rows above j and replaces those below by ``T^{-1} (w_3 + p w_j)``, in closed form
``(T^{-1} z)_i = (z_i - p_i sum_{l < i} p_l z_l / t_{i-1}) / d_i``. After each :meth:`IncrementalGP.add`,
``alpha = L^{-T} w`` (one triangular solve); a prediction is ``mean = m(x) + k_*^T alpha``, ``var_f = k(x, x) -
|L^{-1} k_*|^2``, as :meth:`tcp.gp.exact.ExactGPRegressor.latent`'s, and :meth:`IncrementalGP.predict` is
:func:`~tcp.gp.predictive.predictive_distribution` of it.

*The redundant policy* keeps ``diag(P)``: an append adds the row norms squared of ``L^{-T} S L_c^{-T}`` to the
old entries (``P``'s leading block gains ``(P B) (C - S^T S)^{-1} (P B)^T``) and appends the column norms squared
of ``L_c^{-1}``; a removal subtracts ``P_aj^2 / P_jj`` (the reduced ``P`` is ``P_aa - P_aj P_ja / P_jj``), with
``P e_j`` from two triangular solves. ``1 / P_jj`` is sample j's leave-one-out predictive variance (Rasmussen &
Williams 2006, eq. 5.12): the largest ``P_jj`` marks the sample the others explain best.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
import torch

from tcp.gp.exact import ExactGPRegressor, _kernel_forward
from tcp.gp.kernels import _DTYPE, _sq_dist
from tcp.gp.linalg import _inverse_lower, cholesky_with_jitter
from tcp.gp.predictive import (
    _PREDICT_CHUNK,
    Prediction,
    _check_speed,
    _check_X,
    _check_y,
    one_speed,
    predictive_distribution,
    transform_target,
)

POLICIES = ("oldest", "redundant")
"""How a sample leaves once the budget is exceeded: ``"oldest"``, first in first out; ``"redundant"``, the
sample with the largest ``[K^{-1}]_jj`` (the smallest leave-one-out predictive variance ``1 / [K^{-1}]_jj``:
the one the others predict best), recomputed after each removal."""

_MAX_BLOCK = 256
"""An :meth:`IncrementalGP.add` of more samples is taken in blocks of this many, each followed by its
removals: the buffers then never hold more than ``budget + _MAX_BLOCK`` samples. They grow by doubling below
the budget and to ``budget + 1`` (or ``budget + k`` for the largest block of k seen) at it: every solve runs
over the whole buffer (the identity past ``n``), so a buffer no larger than needed is a faster one."""

_PANEL = 16
"""Columns per matrix product in the rank-1 update of a removal (:func:`_rank1_update_shifted`): of 4, 8, 12,
16 and 32, 12 and 16 were fastest at n = 2000 on the 2-core AMD EPYC VM (interleaved runs; fewer Python steps
against ``O(m^2 _PANEL)`` flops)."""

_EXACT_CLASS = f"{ExactGPRegressor.__module__}.{ExactGPRegressor.__qualname__}"


class Evicted(NamedTuple):
    """The samples an :meth:`IncrementalGP.add` removed, in the order they left, in raw units."""

    X: np.ndarray
    """(m, d) inputs."""
    y: np.ndarray
    """(m,) targets."""


def _solve_lower(L: np.ndarray, B: np.ndarray, trans: bool = False) -> np.ndarray:
    """``L^{-1} B`` (``L^{-T} B`` with ``trans``) for the whole Fortran-ordered factor buffer and ``B`` of as many
    rows: BLAS ``trsv`` for one column (measured 4x faster than ``trsm`` with one column at n = 2000),
    ``trsm`` for more."""
    from scipy.linalg import blas  # deferred: scipy is heavy to import

    if B.ndim == 1:
        return blas.dtrsv(L, B, lower=1, trans=int(trans))
    if B.shape[1] == 1:
        return blas.dtrsv(L, B[:, 0], lower=1, trans=int(trans))[:, None]
    return blas.dtrsm(1.0, L, B, lower=1, trans_a=int(trans))


class _Hypers:
    """The frozen part: hyperparameters, standardisation constants and the kernel's numpy form, read from an
    exact-GP state through :meth:`~tcp.gp.exact.ExactGPRegressor.from_state` on one stand-in sample (which
    checks the kernel class, the config, the parameters and the constants as a saved model's are)."""

    def __init__(self, state: dict):
        if not isinstance(state, dict):
            raise ValueError(f"IncrementalGP needs an exact GP state (a dict), got {type(state).__name__}")
        cls = state.get("class", _EXACT_CLASS)
        if cls != _EXACT_CLASS:
            raise ValueError(f"IncrementalGP needs the state of an {_EXACT_CLASS}, got class {cls!r}")
        if not isinstance(state.get("config"), dict):
            raise ValueError("exact GP state field 'config' must be a mapping of the regressor's arguments")
        try:
            x_mean = np.array(state["x_mean"], dtype=np.float64, ndmin=1)
            y_mean = float(state["y_mean"])
            transform = str(state["config"].get("target_transform", "none"))
        except KeyError as e:
            raise ValueError(f"exact GP state lacks the field {e.args[0]!r}") from None
        stand_in_y = math.exp(y_mean) if transform == "log" and math.isfinite(y_mean) else y_mean
        shell = ExactGPRegressor.from_state(
            {**state, "X_train": x_mean[None, :], "y_train": np.array([stand_in_y]), "info": {}}
        )
        self.head = shell._state_head()
        self.info = dict(state.get("info", {}))
        self.x_mean, self.x_std = shell._x_mean, shell._x_std
        self.y_mean, self.y_std = shell._y_mean, shell._y_std
        self.d = int(self.x_mean.shape[0])
        self.speed_input, self.transform = shell.speed_input, shell.target_transform
        self.covar = shell._model.covar_module
        self.noise, self.outputscale, self.slope = shell._noise_value, shell._outputscale, shell._slope
        self.profile = shell._profile_np
        self.ell = shell._ell if self.profile is not None else None

    def state_fields(self) -> dict:
        """The state's fields other than the samples and ``info`` (copies)."""
        out = {**self.head, "params": {k: v.copy() for k, v in self.head["params"].items()}}
        out.update(x_mean=self.x_mean.copy(), x_std=self.x_std.copy(), y_mean=self.y_mean, y_std=self.y_std)
        return out

    def standardise(self, X: np.ndarray, speed_zero: bool = False) -> np.ndarray:
        """Standardised inputs; ``speed_zero``: the speed column set to 0, as a training set that is one speed
        has it (:func:`~tcp.gp.predictive._standardised_training_X`)."""
        Xs = (X - self.x_mean) / self.x_std
        if speed_zero:
            Xs[:, -1] = 0.0
        return Xs

    def residual(self, y: np.ndarray, Xs: np.ndarray) -> np.ndarray:
        """The standardised fitted target minus the prior mean (``a u`` with ``speed_input``)."""
        r = (transform_target(y, self.transform) - self.y_mean) / self.y_std
        return r - self.slope * Xs[:, -1] if self.speed_input else r

    def features(self, Xs: np.ndarray) -> np.ndarray:
        """What :meth:`cross` keeps per training sample: inputs in length-scale units (numpy path), else ``Xs``."""
        return Xs / self.ell if self.ell is not None else Xs

    def cross(self, xs: np.ndarray, F: np.ndarray, F_sq: np.ndarray | None) -> np.ndarray:
        """``k(xs, train)`` (m, n) for standardised ``xs`` and the training :meth:`features` ``F`` (with their
        squared norms ``F_sq`` on the numpy path)."""
        if self.ell is not None and self.profile is not None:
            b = xs / self.ell
            sq = (F * F).sum(1) if F_sq is None else F_sq
            return self.outputscale * self.profile(_sq_dist(b, F, sq))
        with torch.no_grad():
            out = _kernel_forward(self.covar, torch.as_tensor(xs, dtype=_DTYPE), torch.as_tensor(F, dtype=_DTYPE))
        return out.numpy()

    def block(self, xs: np.ndarray) -> np.ndarray:
        """``k(xs, xs)``, symmetric, without the noise."""
        C = self.cross(xs, self.features(xs), None)
        return 0.5 * (C + C.T)

    def prior(self, xs: np.ndarray) -> np.ndarray:
        """``k(x, x)`` per row of standardised ``xs``."""
        if self.ell is not None:
            return np.full(xs.shape[0], self.outputscale)
        with torch.no_grad():
            return _kernel_forward(self.covar, torch.as_tensor(xs, dtype=_DTYPE), diag=True).numpy().copy()


class _Posterior:
    """The mutable part: the current samples in order of arrival (minus those removed), their standardised
    forms, the factor ``L`` (Fortran order, lower triangle; the identity past ``n``), ``w = L^{-1} r``, ``alpha`` and, for the
    redundant policy, ``diag(K^{-1})``. Every array has ``capacity`` rows; only the first ``n`` are samples."""

    def __init__(self, capacity: int, d: int, redundant: bool):
        self.n = 0
        self.L = np.zeros((capacity, capacity), order="F")
        np.fill_diagonal(self.L, 1.0)
        self.X = np.zeros((capacity, d))
        self.y = np.zeros(capacity)
        self.F = np.zeros((capacity, d))  # _Hypers.features of the standardised inputs
        self.F_sq = np.zeros(capacity)
        self.w = np.zeros(capacity)  # L^{-1} r, r the _Hypers.residual
        self.alpha = np.zeros(capacity)
        self.pdiag = np.zeros(capacity) if redundant else None
        self.one_speed = False
        self.jitter = 0.0

    @property
    def capacity(self) -> int:
        return self.L.shape[0]

    def resized(self, capacity: int) -> _Posterior:
        """A copy with room for ``capacity`` samples (at least ``n``)."""
        n = self.n
        out = _Posterior(capacity, self.X.shape[1], self.pdiag is not None)
        out.L[:n, :n] = self.L[:n, :n]
        for name in ("X", "y", "F", "F_sq", "w", "alpha", "pdiag"):
            src = getattr(self, name)
            if src is not None:
                getattr(out, name)[:n] = src[:n]
        out.n, out.one_speed, out.jitter = n, self.one_speed, self.jitter
        return out

    def padded(self, values: np.ndarray) -> np.ndarray:
        """``values`` (n, ...) as a Fortran array of ``capacity`` rows, zero past ``n`` (a solve's right-hand side)."""
        out = np.zeros((self.capacity, *values.shape[1:]), order="F")
        out[: self.n] = values
        return out

    def solve_alpha(self) -> None:
        """``alpha = L^{-T} w``: a triangular solve on the whole (identity-padded) factor."""
        self.alpha = _solve_lower(self.L, self.padded(self.w[: self.n]), trans=True)

    def store(self, at: int, X, y, F) -> None:
        """Write the per-sample arrays of ``len(X)`` samples from row ``at``."""
        sl = slice(at, at + X.shape[0])
        self.X[sl], self.y[sl], self.F[sl] = X, y, F
        self.F_sq[sl] = (F * F).sum(1)

    def drop_row(self, j: int) -> None:
        """Remove sample j from the per-sample arrays but ``w`` (the rows below move up by one)."""
        n = self.n
        for name in ("X", "y", "F", "F_sq", "alpha", "pdiag"):
            a = getattr(self, name)
            if a is not None:
                a[j : n - 1] = a[j + 1 : n]  # numpy copies overlapping ranges through a buffer


def _c1(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``t_{i-1}``, ``d_i`` and ``beta_i`` of the factor ``T`` of ``I + p p^T`` (module docstring)."""
    t = 1.0 + np.cumsum(p * p)
    t_prev = np.concatenate(([1.0], t[:-1]))
    return t_prev, np.sqrt(t / t_prev), p / np.sqrt(t * t_prev)


def _c1_solve(p: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``T^{-1} z`` for the factor ``T`` of ``I + p p^T``, in ``O(m)`` (module docstring)."""
    t_prev, d, _ = _c1(p)
    tau = np.concatenate(([0.0], np.cumsum(p * z)[:-1]))
    return (z - p * tau / t_prev) / d


def _panel_matrices(p: np.ndarray) -> np.ndarray:
    """The (:data:`_PANEL` + 1)-square matrices of :func:`_rank1_update_shifted`, one per panel of columns:
    ``[[D_J - triu(p_J beta_J^T), -p_J], [beta_J^T, 1]]`` (module docstring), ``p`` zero-padded to whole panels
    (a padded column has ``p = beta = 0``, ``d = 1``: it changes nothing)."""
    _, d, beta = _c1(p)
    nb = -(-p.shape[0] // _PANEL)
    pp, bb, dd = np.zeros(nb * _PANEL), np.zeros(nb * _PANEL), np.ones(nb * _PANEL)
    pp[: p.shape[0]], bb[: p.shape[0]], dd[: p.shape[0]] = p, beta, d
    pp, bb, dd = pp.reshape(nb, _PANEL), bb.reshape(nb, _PANEL), dd.reshape(nb, _PANEL)
    G = np.zeros((nb, _PANEL + 1, _PANEL + 1))
    G[:, :_PANEL, :_PANEL] = -np.triu(pp[:, :, None] * bb[:, None, :])
    diag = np.arange(_PANEL)
    G[:, diag, diag] += dd
    G[:, _PANEL, :_PANEL], G[:, :_PANEL, _PANEL], G[:, _PANEL, _PANEL] = bb, -pp, 1.0
    return G


@functools.lru_cache(maxsize=8)
def _upper(w: int) -> tuple[np.ndarray, np.ndarray]:
    """The strict upper triangle's indices of a w x w block (cached: a removal needs them once per panel)."""
    return np.triu_indices(w, 1)


def _rank1_update_shifted(L: np.ndarray, j0: int, n: int, p: np.ndarray, v: np.ndarray) -> None:
    """Replace the trailing block ``L33 = L[j0+1:n, j0+1:n]`` by the factor of ``L33 L33^T + v v^T`` and move it
    one row and one column up and left, to ``L[j0:n-1, j0:n-1]`` (in place; lower triangle).

    ``p = L33^{-1} v`` is given. Per panel of :data:`_PANEL` columns (module docstring), the panel with ``u`` as
    an extra column, copied to a work array that stays in cache, times its :func:`_panel_matrices` matrix gives
    the new columns and the next ``u``, written one column left, over columns already read: the shift costs no
    pass of its own. The strict upper triangle of each diagonal block, where rounding leaves a residue of the
    cancelled terms, is reset to 0 (the next removal's product reads it, times zeros; left, it would grow)."""
    m = n - j0 - 1
    G = _panel_matrices(p)
    u = v.copy()
    work = np.zeros((m, _PANEL + 1), order="F")
    out = np.empty((m, _PANEL + 1), order="F")
    for b, c in enumerate(range(0, m, _PANEL)):
        w, rows = min(_PANEL, m - c), m - c
        if w < _PANEL:
            work[:, w:_PANEL] = 0.0  # the last panel's padded columns
        work[:rows, :w] = L[j0 + 1 + c : n, j0 + 1 + c : j0 + 1 + c + w]
        work[:rows, _PANEL] = u[c:]
        np.matmul(work[:rows], G[b], out=out[:rows])
        L[j0 + c : n - 1, j0 + c : j0 + c + w] = out[:rows, :w]
        block = L[j0 + c : j0 + c + w, j0 + c : j0 + c + w]
        block[_upper(w)] = 0.0
        u[c:] = out[:rows, _PANEL]


def _remove(post: _Posterior, j: int) -> None:
    """Remove sample j from the factor, ``diag(K^{-1})`` and the per-sample arrays: ``O(n^2)``."""
    n, L = post.n, post.L
    p = None
    if post.pdiag is not None:  # P e_j = L^{-T} L^{-1} e_j, before L changes
        e = np.zeros(post.capacity)
        e[j] = 1.0
        x = _solve_lower(L, e)  # [0, 1 / l22, -L33^{-1} l32 / l22]: p comes with it
        p = -x[j + 1 : n] * L[j, j]
        q = _solve_lower(L, x, trans=True)[:n]
        post.pdiag[:n] -= q * q / q[j]
    if j < n - 1:
        v = L[j + 1 : n, j].copy()
        if p is None:
            rhs = np.zeros(post.capacity)
            rhs[j + 1 : n] = v  # zero above: the solution is L33^{-1} v below row j, 0 above
            p = _solve_lower(L, rhs)[j + 1 : n]
        post.w[j : n - 1] = _c1_solve(p, post.w[j + 1 : n] + p * post.w[j])
        if j > 0:
            L[j : n - 1, :j] = L[j + 1 : n, :j]
        _rank1_update_shifted(L, j, n, p, v)
    L[n - 1, :] = 0.0  # the freed last row joins the identity past n
    L[n - 1, n - 1] = 1.0
    post.drop_row(j)
    post.n = n - 1


def _append(hy: _Hypers, post: _Posterior, X: np.ndarray, y: np.ndarray) -> bool:
    """Extend the factor by k samples (the bordered Cholesky step of the module docstring), ``O(n^2 k)``.

    Returns False, changing nothing, where the Schur complement ``C - S^T S`` does not factor (a duplicate
    sample at a near-zero noise): the caller then refactors with jitter."""
    from scipy.linalg import lapack, solve_triangular  # deferred: scipy is heavy to import

    n, k = post.n, X.shape[0]
    Xs = hy.standardise(X, post.one_speed)
    F = hy.features(Xs)
    C = hy.block(Xs)
    C[np.diag_indices(k)] += hy.noise + post.jitter
    if n:
        S = _solve_lower(post.L, post.padded(hy.cross(Xs, post.F[:n], post.F_sq[:n]).T))
        C -= S[:n].T @ S[:n]
    Lc, info = lapack.dpotrf(C, lower=1, clean=1)
    if info != 0:
        return False
    if post.pdiag is not None:
        if n:
            SP = _solve_lower(post.L, S, trans=True)[:n]
            Z = solve_triangular(Lc, SP.T, lower=True)
            post.pdiag[:n] += (Z * Z).sum(0)
        Lc_inv = solve_triangular(Lc, np.eye(k), lower=True)
        post.pdiag[n : n + k] = (Lc_inv * Lc_inv).sum(0)
    if n:
        post.L[n : n + k, :n] = S[:n].T
    post.L[n : n + k, n : n + k] = Lc
    r = hy.residual(y, Xs)
    post.w[n : n + k] = solve_triangular(Lc, r - S[:n].T @ post.w[:n] if n else r, lower=True)
    post.store(n, X, y, F)
    post.n = n + k
    return True


def _built(hy: _Hypers, X: np.ndarray, y: np.ndarray, capacity: int, redundant: bool) -> _Posterior:
    """A posterior factored from scratch on samples ``X``, ``y`` (raw units): ``O(n^3)``, with the batch GP's
    jitter escalation (:func:`~tcp.gp.linalg.cholesky_with_jitter`) and its rule for a training set at one
    speed (:func:`~tcp.gp.predictive.one_speed`)."""
    n = X.shape[0]
    post = _Posterior(max(capacity, n), hy.d, redundant)
    if n == 0:
        return post
    post.one_speed = one_speed(X, hy.speed_input)
    Xs = hy.standardise(X, post.one_speed)
    F = hy.features(Xs)
    K = hy.cross(Xs, F, None)
    K = 0.5 * (K + K.T)
    K[np.diag_indices(n)] += hy.noise
    L, jitter, _ = cholesky_with_jitter(torch.from_numpy(K))
    post.L[:n, :n] = L.numpy()
    post.jitter = float(jitter)
    if post.pdiag is not None:  # diag(K^{-1}): the column norms squared of L^{-1}
        post.pdiag[:n] = (np.tril(_inverse_lower(L.numpy())) ** 2).sum(0)
    post.store(0, X, y, F)
    post.n = n
    post.w[:n] = _solve_lower(post.L, post.padded(hy.residual(y, Xs)))[:n]
    post.solve_alpha()
    return post


def _checked(hy: _Hypers, X, y) -> tuple[np.ndarray, np.ndarray]:
    """``X`` (k, d) and ``y`` (k,) as float64, or ValueError naming what is wrong: non-finite values, a width
    other than the GP's, a length other than X's, a speed not > 0, a target the transform refuses."""
    X = _check_X(X)
    if X.shape[1] != hy.d:
        raise ValueError(f"X has {X.shape[1]} features, the GP takes {hy.d}")
    y = _check_y(y, X.shape[0])
    _check_speed(X, hy.speed_input)
    transform_target(y, hy.transform)  # ValueError for y <= 0 under "log"
    return X, y


class IncrementalGP:
    """Exact GP regression with frozen hyperparameters, updated one sample (or k) at a time under a budget.

    The hyperparameters (the GPyTorch parameters of :meth:`~tcp.gp.exact.ExactGPRegressor.get_state`), the
    kernel, the regressor's config and the standardisation constants (``x_mean``, ``x_std``, ``y_mean``,
    ``y_std``; with ``speed_input`` also the mean's slope and the kernel's training speed range, both among
    the parameters) stay those of the state it was built from, until :meth:`rebase`. Its posterior is at
    every moment that of ``ExactGPRegressor.from_state(self.get_state())``, the batch GP on the same samples
    with the same hyperparameters and constants (tested to 1e-8), but an :meth:`add` costs ``O(n^2)`` per
    sample instead of that refactorisation's ``O(n^3)`` (module docstring; ``benchmarks/bench_incremental.py``).

    Build it with :meth:`from_regressor` or :meth:`from_state`; not thread-safe (an :meth:`add` changes the
    factor in place): a caller that predicts on one thread and adds on another holds a lock.

    Two things the batch GP decides from the samples are decided the same way here, and each costs a
    refactorisation when it changes: whether a speed-aware GP's samples are one speed (their speeds' sd below
    :data:`~tcp.gp.predictive.SPEED_SD_MIN`: the training rows' speed column is then 0,
    :func:`~tcp.gp.predictive._standardised_training_X`), and the jitter: where an append's Schur complement
    does not factor, the whole set is refactored with the batch GP's escalation
    (:func:`~tcp.gp.linalg.cholesky_with_jitter`), and that absolute jitter stays on the diagonal until
    :meth:`rebase`. Only a set that is singular to rounding (an exact duplicate at a noise near 1e-16 of the
    output scale) can tell the two apart: whether its factor fails then depends on the order of the
    roundings, and the batch GP drops a jitter again once the duplicate has left.

    Parameters
    ----------
    hypers, posterior
        Internal; use the constructors.
    budget : int
        The most samples held; memory is ``capacity^2`` doubles for the factor, ``capacity <= budget + 256``.
    policy : {"oldest", "redundant"}
        Which sample leaves past the budget (:data:`POLICIES`).
    """

    def __init__(self, hypers: _Hypers, posterior: _Posterior, budget: int, policy: str):
        self._core = (hypers, posterior)
        self._budget, self._policy = budget, policy
        self._added = self._evicted = 0

    # -- construction -------------------------------------------------------------------------------

    @classmethod
    def from_regressor(
        cls, reg: ExactGPRegressor, budget: int = 2000, policy: str = "oldest", keep_samples: bool = True
    ) -> IncrementalGP:
        """An incremental GP with a fitted exact GP's hyperparameters and constants (see :meth:`from_state`)."""
        if not isinstance(reg, ExactGPRegressor):
            raise ValueError(f"IncrementalGP.from_regressor needs a fitted ExactGPRegressor, got {type(reg).__name__}")
        return cls.from_state(reg.get_state(), budget=budget, policy=policy, keep_samples=keep_samples)

    @classmethod
    def from_state(
        cls, state: dict, budget: int = 2000, policy: str = "oldest", keep_samples: bool = True
    ) -> IncrementalGP:
        """An incremental GP from an exact GP's saved state (:meth:`~tcp.gp.exact.ExactGPRegressor.get_state`).

        Parameters
        ----------
        state : dict
        budget : int
            At least 1.
        policy : {"oldest", "redundant"}
        keep_samples : bool
            True: start from the state's own training samples (prior knowledge), their rows taken as the order
            of arrival and trimmed to ``budget`` by the policy ("oldest" keeps the last ``budget`` rows;
            "redundant" factors them all once and removes one at a time). False: start with no sample
            (predictions are then the prior).
        """
        if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 1:
            raise ValueError(f"budget must be an integer >= 1, got {budget!r}")
        if policy not in POLICIES:
            raise ValueError(f"policy {policy!r} is unknown; allowed: {list(POLICIES)}")
        hy = _Hypers(state)
        budget = int(budget)
        X = np.zeros((0, hy.d))
        y = np.zeros(0)
        if keep_samples:
            if "X_train" not in state or "y_train" not in state:
                raise ValueError("keep_samples=True needs the state's 'X_train' and 'y_train'")
            X, y = _checked(hy, state["X_train"], state["y_train"])
            if policy == "oldest":
                X, y = X[-budget:], y[-budget:]
        capacity = min(max(64, 2 * X.shape[0]), budget + 1)
        post = _built(hy, X, y, capacity, policy == "redundant")
        self = cls(hy, post, budget, policy)
        if post.n > budget:  # the redundant policy's trimming (not counted in info's incremental_evicted)
            self._evict(hy, post, [], [])
            post.solve_alpha()
            self._core = (hy, post.resized(budget + 1))
            self._evicted = 0
        return self

    # -- properties ---------------------------------------------------------------------------------

    @property
    def n(self) -> int:
        """Samples held now."""
        return self._core[1].n

    @property
    def budget(self) -> int:
        """The most samples held after any :meth:`add`."""
        return self._budget

    @property
    def policy(self) -> str:
        """Which sample leaves past the budget (:data:`POLICIES`)."""
        return self._policy

    @property
    def capacity(self) -> int:
        """Rows of the buffers (the factor is ``capacity x capacity`` doubles): at most ``budget + 256``."""
        return self._core[1].capacity

    # -- updates ------------------------------------------------------------------------------------

    def add(self, X, y) -> Evicted:
        """Add k labelled samples and remove those past the budget by the policy.

        The factor is extended by the k x k block of the module docstring (``O(n^2 k)``), then each sample
        past ``budget`` is removed by a rank-1 update of its trailing block (``O(n^2)``), then ``alpha`` is
        solved again (``O(n^2)``). More than 256 samples go in blocks of 256, each followed by its removals.

        Parameters
        ----------
        X : (k, d) array_like of float
            Raw inputs, as the regressor's (with ``speed_input`` the last column the speed, > 0).
        y : (k,) array_like of float
            Raw targets (> 0 under ``target_transform="log"``).

        Returns
        -------
        Evicted
            The removed samples (possibly some of those just added), in the order they left.

        Raises
        ------
        ValueError
            For non-finite values, a wrong width or length, or a target the transform refuses; the GP is
            then unchanged.
        """
        hy, post = self._core
        X, y = _checked(hy, X, y)
        gone_X: list[np.ndarray] = []
        gone_y: list[float] = []
        for start in range(0, X.shape[0], _MAX_BLOCK):
            Xb, yb = X[start : start + _MAX_BLOCK], y[start : start + _MAX_BLOCK]
            need = post.n + Xb.shape[0]
            if need > post.capacity:
                post = post.resized(max(need, min(2 * post.capacity, self._budget + 1)))
                self._core = (hy, post)
            if not _append(hy, post, Xb, yb):
                post = self._rebuilt(hy, post, Xb, yb)
            self._added += Xb.shape[0]
            self._evict(hy, post, gone_X, gone_y)
            if hy.speed_input and one_speed(post.X[: post.n], True) != post.one_speed:
                post = self._rebuilt(hy, post)
        post.solve_alpha()
        return Evicted(np.array(gone_X).reshape(-1, hy.d), np.array(gone_y, dtype=np.float64))

    def _rebuilt(self, hy: _Hypers, post: _Posterior, X_new=None, y_new=None) -> _Posterior:
        """Refactor the current samples (and ``X_new``, ``y_new``) from scratch and install the result."""
        X, y = post.X[: post.n], post.y[: post.n]
        if X_new is not None:
            X, y = np.concatenate([X, X_new]), np.concatenate([y, y_new])
        fresh = _built(hy, X, y, post.capacity, post.pdiag is not None)
        self._core = (hy, fresh)
        return fresh

    def _evict(self, hy: _Hypers, post: _Posterior, gone_X: list, gone_y: list) -> None:
        while post.n > self._budget:
            j = 0 if post.pdiag is None else int(np.argmax(post.pdiag[: post.n]))
            gone_X.append(post.X[j].copy())
            gone_y.append(float(post.y[j]))
            _remove(post, j)
            self._evicted += 1

    def rebase(self, source: ExactGPRegressor | dict) -> None:
        """Swap in the hyperparameters, constants, kernel and config of ``source`` (a fitted exact GP, or its
        :meth:`~tcp.gp.exact.ExactGPRegressor.get_state`; its samples are not used), keeping this GP's samples.

        The new factor is computed in full (``O(n^3)``: a caller runs this off the prediction path) before it
        replaces the old one in a single assignment; where anything fails (a state that does not rebuild, a
        width that does not match the samples, a target its transform refuses) nothing changes."""
        if isinstance(source, ExactGPRegressor):
            source = source.get_state()
        hy_old, post = self._core
        hy = _Hypers(source)
        if hy.d != hy_old.d:
            raise ValueError(f"the new state takes {hy.d} features, this GP's samples have {hy_old.d}")
        X, y = post.X[: post.n].copy(), post.y[: post.n].copy()
        _checked(hy, X, y)
        fresh = _built(hy, X, y, post.capacity, post.pdiag is not None)
        self._core = (hy, fresh)

    def set_hypers(self, params: dict) -> None:
        """Swap in new GPyTorch parameters (the ``params`` of an exact GP's state, e.g. refitted elsewhere),
        keeping the kernel, config and constants: :meth:`rebase` with only ``params`` changed."""
        hy = self._core[0]
        self.rebase({**hy.state_fields(), "params": params, "info": {}})

    # -- prediction ---------------------------------------------------------------------------------

    def latent(self, X) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and variance of the latent ``f`` in standardised units, as
        :meth:`tcp.gp.exact.ExactGPRegressor.latent`: ``mean = m(x) + k_*^T alpha``,
        ``var_f = k(x, x) - |L^{-1} k_*|^2`` (a triangular solve per chunk of test points). With no sample it
        is the prior.

        Returns
        -------
        mean, var_f : (m,) ndarray of float64
        """
        hy, post = self._core
        X = _check_X(X)
        if X.shape[1] != hy.d:
            raise ValueError(f"X has {X.shape[1]} features, the GP takes {hy.d}")
        Xs = hy.standardise(_check_speed(X, hy.speed_input))
        n = post.n
        mean = np.empty(X.shape[0])
        var_f = np.empty(X.shape[0])
        for i in range(0, X.shape[0], _PREDICT_CHUNK):
            xc = Xs[i : i + _PREDICT_CHUNK]
            sl = slice(i, i + xc.shape[0])
            mean[sl] = hy.slope * xc[:, -1] if hy.speed_input else 0.0
            var_f[sl] = hy.prior(xc)
            if n == 0:
                continue
            Ks = hy.cross(xc, post.F[:n], post.F_sq[:n])
            mean[sl] += Ks @ post.alpha[:n]
            V = _solve_lower(post.L, post.padded(Ks.T))[:n]
            var_f[sl] -= np.einsum("ij,ij->j", V, V)
        return mean, var_f

    def predict(self, X) -> Prediction:
        """Posterior predictive distribution in target units, as :meth:`tcp.gp.exact.ExactGPRegressor.predict`
        (:func:`~tcp.gp.predictive.predictive_distribution`; log-normal under ``target_transform="log"``)."""
        hy = self._core[0]
        mean_s, var_s = self.latent(X)
        scale2 = hy.y_std**2
        return predictive_distribution(
            mean_s * hy.y_std + hy.y_mean, np.maximum(var_s, 0.0) * scale2, hy.noise * scale2, hy.transform
        )

    # -- state --------------------------------------------------------------------------------------

    def get_state(self) -> dict:
        """An :meth:`~tcp.gp.exact.ExactGPRegressor.get_state` of the batch GP on the current samples with the
        frozen hyperparameters and constants: ``ExactGPRegressor.from_state`` of it rebuilds this posterior.
        ``info`` is the source state's, with ``n_train`` now and ``incremental_*`` counts.

        Raises
        ------
        ValueError
            With no sample (an exact GP state holds at least one).
        """
        hy, post = self._core
        if post.n == 0:
            raise ValueError("IncrementalGP holds no samples: an exact GP state needs at least one (add some first)")
        info = {
            **hy.info,
            "n_train": post.n,
            "jitter": post.jitter,
            "incremental_budget": self._budget,
            "incremental_policy": self._policy,
            "incremental_added": self._added,
            "incremental_evicted": self._evicted,
        }
        return {
            **hy.state_fields(),
            "X_train": post.X[: post.n].copy(),
            "y_train": post.y[: post.n].copy(),
            "info": info,
        }

    def __repr__(self) -> str:
        return f"IncrementalGP(n={self.n}, budget={self._budget}, policy={self._policy!r})"
