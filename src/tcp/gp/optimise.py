"""How the exact GP's hyperparameters are optimised: the start's noise, L-BFGS-B in log variables, its end.

:func:`_nearest_neighbour_noise` (clipped to :data:`_NOISE_START`) is the first start's noise variance;
:func:`minimise_negative_lml` runs SciPy's L-BFGS-B on ``-LML / n`` in the logs of the positive
hyperparameters (:func:`_log_from_raw`, :func:`_raw_from_log`, :func:`_log_gradient`);
:func:`optimiser_status` (:func:`projected_gradient_norm`) reports how it ended. The LML itself is
:mod:`tcp.gp.lml`'s; :class:`tcp.gp.exact.ExactGPRegressor` puts them together.
"""

from __future__ import annotations

import math
import time
from typing import Any

import gpytorch
import numpy as np
import torch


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
        r = torch.as_tensor(rows[i : i + 256])
        d = torch.cdist(Xs[r], Xs)
        d[torch.arange(len(r)), r] = math.inf
        diffs.append(ys[r] - ys[d.argmin(1)])
    return float(0.5 * torch.cat(diffs).square().mean())


_NOISE_START = (0.01, 0.9)
"""The start's noise variance (standardised target) is :func:`_nearest_neighbour_noise` clipped to this range."""


def _softplus_positive(constraint) -> bool:
    """Whether a GPyTorch constraint maps its raw parameter to ``softplus(raw) + lower`` with no upper bound
    (``Positive``, ``GreaterThan``: every hyperparameter of tcp's kernels and likelihood)."""
    return (
        isinstance(constraint, gpytorch.constraints.GreaterThan)
        and constraint.enforced
        and not math.isfinite(float(constraint.upper_bound))
        and isinstance(constraint._transform, torch.nn.Softplus)
        and float(constraint._transform.beta) == 1.0
    )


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


_ABOVE_MIN = 1e-6
"""A variable optimised as its value above its lower bound (``above`` in :func:`minimise_negative_lml`) is
kept at least this fraction of that bound above it: the constraint's inverse is -inf at the bound itself
(as :class:`~tcp.gp.kernels.SpeedTrendMean`'s setter does)."""


def _above_from_raw(raw: np.ndarray) -> np.ndarray:
    """``softplus(raw)``: a softplus-constrained hyperparameter's value above its lower bound."""
    return np.logaddexp(0.0, raw)


def _raw_from_above(v: np.ndarray) -> np.ndarray:
    """Inverse of :func:`_above_from_raw` (``v > 0``)."""
    return v + np.log(-np.expm1(-v))


def _above_gradient(raw: np.ndarray, grad_raw: np.ndarray) -> np.ndarray:
    """The gradient in the values of :func:`_above_from_raw` from the gradient in the raw parameters:
    ``d/dv = d/draw / sigmoid(raw)``."""
    u = np.exp(-np.abs(raw))
    sigmoid = np.where(raw >= 0, 1.0 / (1.0 + u), u / (1.0 + u))
    return grad_raw / sigmoid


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
    return {
        "converged": bool(success or pg <= pgtol),
        "optimizer_success": success,
        "optimizer_status": int(res.status),
        "optimizer_message": message,
        "projected_gradient": pg,
        "pgtol": float(pgtol),
    }


def minimise_negative_lml(
    named, lml, n: int, max_iter: int, pgtol: float, ftol: float, log_space: bool = True, trace=None, above=()
):
    """Maximise a GP's LML from its parameters' current values by L-BFGS-B (SciPy, the optimiser scikit-learn
    uses) on ``-LML / n``, leaving the parameters at the end point.

    The optimiser's variables are the logs of the hyperparameters above their lower bounds where
    ``log_space`` and the constraint is a softplus one (:func:`_softplus_positive`), the raw parameters
    elsewhere (unconstrained: GPyTorch's constraints keep each above its lower bound). In log variables a
    length scale of 4 and a noise of 0.01 move alike; in the raw (softplus-inverse) parameters the first
    moves linearly, the second logarithmically, which cost L-BFGS-B evaluations (``benchmarks/gp_start.py``).

    The parameters in ``above`` are optimised as their values above their lower bounds instead, each bounded
    below (L-BFGS-B's box, :data:`_ABOVE_MIN` times the bound): a location parameter whose optimum may sit on
    its bound. In the log of its distance to the bound, such a parameter drifts towards -inf at a gradient
    that shrinks with that distance, an evaluation or two per unit of the log (the speed-aware GP's slope at
    its floor took 28 of a fit's 41 evaluations, ``benchmarks/bench_gp.py --speed``); with the bound in the
    box, L-BFGS-B steps onto it and holds it there.

    ``torch.optim.LBFGS`` converged in as many iterations, but constructing any torch optimiser
    imports ``torch._dynamo`` (2.2 s, measured) — more than a whole fit of the smaller class.

    Parameters
    ----------
    named : list of (torch.nn.Parameter, gpytorch constraint)
        The trainable parameters, in the order GPyTorch names them.
    lml : callable
        ``lml()``: the 0-d LML tensor at the parameters' current values, differentiable in them; not finite
        outside the positive-definite region (a huge loss there, so the line search backs off).
    n : int
        Training samples (the loss is the negative LML per sample).
    max_iter, pgtol, ftol : int, float, float
        L-BFGS-B's iterations (at most twice as many evaluations) and its tolerances on the projected
        gradient and on the relative change of the loss.
    log_space : bool
    trace : list, optional
        Gets ``(time.perf_counter(), lml)`` at the end of every evaluation (value and gradient): the
        optimiser's trajectory, for benchmarks.
    above : collection of torch.nn.Parameter
        Parameters of ``named`` (softplus constraints with a lower bound > 0) optimised as their values
        above that bound, bounded below.

    Returns
    -------
    (lml, iterations, evaluations, status), ``status`` from :func:`optimiser_status`.
    """
    from scipy.optimize import minimize  # deferred: scipy is heavy to import

    objective = _NegativeLml(named, lml, n, log_space, trace, above)
    bounds = objective.bounds()
    res = minimize(
        objective,
        objective.start(),
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        options={"maxiter": max_iter, "maxfun": 2 * max_iter, "gtol": pgtol, "ftol": ftol, "maxcor": 20},
    )
    value = objective.lml_at(np.asarray(res.x, dtype=np.float64))
    return value, int(res.nit), int(res.nfev), optimiser_status(res, pgtol, bounds)


class _NegativeLml:
    """L-BFGS-B's objective: ``-LML / n`` and its gradient in the optimiser's variables (see
    :func:`minimise_negative_lml`, whose arguments these are), an evaluation setting the parameters."""

    def __init__(self, named, lml, n: int, log_space: bool, trace=None, above=()):
        self.params = [p for p, _ in named]
        self.sizes = [p.numel() for p in self.params]
        self.lower = np.full(sum(self.sizes), -np.inf)  # the bound of each variable in above, -inf elsewhere
        self.above = np.zeros(sum(self.sizes), dtype=bool)
        offsets = np.cumsum([0, *self.sizes])
        for (p, c), i, j in zip(named, offsets[:-1], offsets[1:]):
            if not any(p is q for q in above):
                continue
            if not (_softplus_positive(c) and float(c.lower_bound) > 0):
                raise ValueError(f"above: a parameter's constraint must be softplus above a bound > 0, got {c!r}")
            self.above[i:j] = True
            self.lower[i:j] = _ABOVE_MIN * float(c.lower_bound)
        logs = [np.full(p.numel(), log_space and _softplus_positive(c)) for p, c in named]
        self.logs = np.concatenate(logs) & ~self.above
        self.lml, self.n, self.trace = lml, n, trace
        self.last: dict[str, Any] = {}  # the LML at the last evaluated point, so the optimum's is not computed twice

    def bounds(self) -> list | None:
        """L-BFGS-B's box: ``(bound, None)`` for each variable in ``above``, ``(None, None)`` elsewhere; None
        (no box) where there is none."""
        if not self.above.any():
            return None
        return [(float(b), None) if a else (None, None) for a, b in zip(self.above, self.lower)]

    def start(self) -> np.ndarray:
        """The optimiser's variables at the parameters' current values (inside the box)."""
        raw0 = torch.cat([p.detach().reshape(-1) for p in self.params]).numpy().astype(np.float64)
        x = _log_from_raw(raw0, self.logs)
        return np.where(self.above, np.maximum(_above_from_raw(raw0), self.lower), x)

    def _gradient(self, raw, grad) -> np.ndarray:
        """The gradient in the optimiser's variables from the gradient in the raw parameters."""
        g = _log_gradient(raw, grad, self.logs)
        return np.where(self.above, _above_gradient(np.where(self.above, raw, 0.0), grad), g)

    def assign(self, x) -> np.ndarray:
        """Set the parameters to the optimiser's variables ``x``; returns the raw parameters."""
        raw = _raw_from_log(x, self.logs)
        if self.above.any():
            raw = np.where(self.above, _raw_from_above(np.where(self.above, x, 1.0)), raw)
        with torch.no_grad():
            for p, chunk in zip(self.params, np.split(raw, np.cumsum(self.sizes)[:-1])):
                p.copy_(torch.from_numpy(chunk).reshape(p.shape))
        return raw

    def __call__(self, x) -> tuple:
        """``(loss, gradient)`` at ``x``: a huge loss and no gradient outside the positive-definite region."""
        raw = self.assign(x)
        for p in self.params:
            p.grad = None
        value = self.lml()
        self.last.update(x=x.copy(), lml=float(value.detach()))
        if not torch.isfinite(value):
            # outside the positive-definite region: a huge loss, so the line search backs off
            if self.trace is not None:
                self.trace.append((time.perf_counter(), -math.inf))
            return 1e10, np.zeros_like(x)
        loss = -value / self.n
        loss.backward()
        grad = torch.cat([p.grad.reshape(-1) for p in self.params]).numpy().astype(np.float64)
        if self.trace is not None:
            self.trace.append((time.perf_counter(), self.last["lml"]))
        return float(loss.detach()), self._gradient(raw, grad)

    def lml_at(self, x) -> float:
        """Leave the parameters at ``x`` (the optimiser's end point) and return the LML there."""
        self.assign(x)
        if "x" in self.last and np.array_equal(self.last["x"], x):
            return self.last["lml"]
        with torch.no_grad():
            return float(self.lml())
