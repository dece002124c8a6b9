"""The exact GP regressor (SPEC §7, thesis eq. 3.18-3.27): :class:`ExactGPRegressor` and its config.

The fit maximises the exact log marginal likelihood (:mod:`tcp.gp.lml`: :class:`~tcp.gp.lml._GaussianLML`
on a GPyTorch kernel matrix, or :class:`~tcp.gp.lml._IsotropicLML` on fixed training distances for an
isotropic kernel with a formula; :mod:`tcp.gp.speed_lml` for the speed-aware kernel) by L-BFGS-B with its analytic gradient, from a start whose noise comes
from the targets' nearest-neighbour differences (:mod:`tcp.gp.optimise`, whose
:func:`~tcp.gp.optimise.optimiser_status` reports how the optimiser ended). The posterior is cached once
(``alpha``, ``L^{-1}``, :mod:`tcp.gp.linalg`) and predictions are triangular products. The stage contract
is :class:`tcp.stages.regressor.Regressor`.
"""

from __future__ import annotations

import math
import time
import warnings
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

import gpytorch
import numpy as np
import torch

from tcp.gp.fitted import FittedGP
from tcp.gp.kernels import (
    _DTYPE,
    RbfKernel,
    ScaledKernel,
    _built_kernel,
    check_kernel,
    _speed_mean,
    _speed_start,
    _sq_dist,
    _start_hypers,
)
from tcp.gp.linalg import _inverse_lower, _lower_times, cholesky_with_jitter
from tcp.gp.lml import _GaussianLML, _IsotropicLML
from tcp.gp.optimise import _NOISE_START, _nearest_neighbour_noise, minimise_negative_lml
from tcp.gp.speed_lml import speed_lml, speed_train_data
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


def _kernel_forward(covar_module, x1, x2=None, diag=False):
    """Dense ``k(x1, x2)`` (or its diagonal) straight from the GPyTorch kernel's ``forward``, bypassing the
    lazy ``__call__`` machinery (about 0.4 ms per call at one test point)."""
    out = covar_module.forward(x1, x1 if x2 is None else x2, diag=diag)
    return out.to_dense() if hasattr(out, "to_dense") else out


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
        ``speed_slope``). Fitted on the blocked analytic path of :mod:`tcp.gp.speed_lml` (the texture
        kernel isotropic or ARD; GPyTorch's matrix and autograd, :class:`_GaussianLML`, for a kernel without
        a torch formula); predictions through GPyTorch.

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
        for key, value, low in (
            ("max_cholesky_size", max_cholesky_size, 1),
            ("max_iter", max_iter, 1),
            ("restarts", restarts, 0),
            ("min_samples", min_samples, 1),
        ):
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
        self._info: dict[str, Any] = {}
        self._trace: list[
            tuple[float, float]
        ] = []  # (time.perf_counter(), lml) of every evaluation of the last fit's optimiser

    # -- configuration ------------------------------------------------------------------------------

    def _config(self):
        return {
            "max_cholesky_size": self.max_cholesky_size,
            "optimizer": self.optimizer,
            "max_iter": self.max_iter,
            "restarts": self.restarts,
            "seed": self.seed,
            "min_noise": self.min_noise,
            "min_samples": self.min_samples,
            "target_transform": self.target_transform,
            "speed_input": self.speed_input,
        }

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

    def fit(self, X, y, warm: dict | None = None):
        """Standardise, maximise the exact LML, and cache the posterior. Returns ``self``.

        Parameters
        ----------
        X : (n, d) array_like of float
        y : (n,) array_like of float
            With ``target_transform="log"``, every value must be > 0.
        warm : dict, optional
            A warm start: the ``params`` of an earlier fit's :meth:`get_state` (the GPyTorch parameters by
            name; buffers such as a speed kernel's training speed range are taken from ``X``, not from it).
            It is tried as one more start, after the first (:meth:`_start`) and any random restarts, and the
            best optimum wins: the online learner's background refits (:mod:`tcp.online.learner`) use it,
            and a warm start alone can keep a GP in a poor basin found on fewer data (``bench_online.py``
            met an interpolating one: noise at its floor, a tiny length scale).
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
        if warm is not None:
            starts.append({**starts[0], "warm": warm})
        for start in starts:
            self._set_hypers(model, likelihood, start)
            if "warm" in start:
                _load_warm(model, start["warm"])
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
        self._info.update(
            lml=float(best[0]),
            n_train=n,
            n_features=d,
            max_cholesky_size=self.max_cholesky_size,
            iterations=iterations,
            evaluations=evaluations,
            optimise_seconds=t_opt,
            fit_seconds=time.perf_counter() - t0,
            target_transform=self.target_transform,
            **best[2],
            **cache,
        )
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
        return {
            "outputscale": 10 ** (2 * u[0] - 1),
            "lengthscale": math.sqrt(d) * 10 ** (2 * u[1] - 1.3),
            "noise": 10 ** (-3 * u[2]),
        }

    def _set_hypers(self, model, likelihood, start):
        _start_hypers(model.covar_module, start["outputscale"], start["lengthscale"], start.get("speed_lengthscale"))
        if "slope" in start:
            model.mean_module.slope = start["slope"]
        likelihood.noise = max(start["noise"], 10 * self.min_noise)

    def _lml(self, model, likelihood, Xs, ys, distances=None):
        """Exact LML at the model's hyperparameters, differentiable in them. With ``distances`` (from
        :meth:`_train_data`: a kernel with a ``formula`` and its ``formula_grad``) through :class:`_IsotropicLML`
        or, speed-aware, :func:`~tcp.gp.speed_lml.speed_lml`; else GPyTorch builds the kernel matrix and
        :class:`_GaussianLML` differentiates the LML in it (the two agree to 1e-9, tested)."""
        noise = likelihood.noise.reshape(())
        if distances is not None and self.speed_input:
            return speed_lml(self.kernel, distances, model, likelihood, ys)
        if distances is not None:
            ck = model.covar_module
            shape = self.kernel.shape_params(ck.base_kernel)
            return _IsotropicLML.apply(
                self.kernel,
                distances,
                ys,
                tuple(shape),
                ck.outputscale.reshape(()),
                ck.base_kernel.lengthscale.reshape(()),
                noise,
                *shape.values(),
            )
        with self._settings():
            K = model.covar_module(Xs).to_dense()
        if self.speed_input:  # the prior mean a u (tcp.gp.kernels.SpeedTrendMean): the LML of the residual
            ys = ys - model.mean_module(Xs)
        return _GaussianLML.apply(K, noise, ys)

    def _optimise(self, model, likelihood, Xs, ys, trace=None):
        """Maximise the LML from the model's current hyperparameters by L-BFGS-B on ``-LML / n``, in the logs
        of the hyperparameters (:attr:`_LOG_SPACE`), to :attr:`PGTOL` and :attr:`FTOL`
        (:func:`~tcp.gp.optimise.minimise_negative_lml`). Returns ``(lml, iterations, evaluations, status)``,
        ``status`` from :func:`~tcp.gp.optimise.optimiser_status`. A list ``trace`` gets
        ``(time.perf_counter(), lml)`` at the end of every evaluation (value and gradient): the optimiser's
        trajectory, for benchmarks. A kernel with a formula is evaluated on training arrays computed once
        here (:meth:`_train_data`). A speed-aware GP's slope is a variable of its own, its floor a bound of
        L-BFGS-B's box (``above``)."""
        model.train()
        likelihood.train()
        named = [(p, c) for _, p, c in model.named_parameters_and_constraints() if p.requires_grad]
        distances = self._train_data(model, Xs)
        return minimise_negative_lml(
            named,
            lambda: self._lml(model, likelihood, Xs, ys, distances),
            ys.shape[0],
            self.max_iter,
            self.PGTOL,
            self.FTOL,
            self._LOG_SPACE,
            trace,
            above=[model.mean_module.raw_slope] if self.speed_input else (),
        )

    def _train_data(self, model, Xs) -> dict | None:
        """A fit's fixed arrays for the blocked analytic LML of tcp's own kernels: the training distances of
        an isotropic kernel (:meth:`~tcp.gp.kernels.ScaledKernel.train_distances`), or those of a speed-aware
        one (:func:`~tcp.gp.speed_lml.speed_train_data`, isotropic or ARD texture); None for GPyTorch's
        matrix and autograd (a plugin's kernel without a torch formula, an ARD speed-blind kernel)."""
        if not isinstance(self.kernel, ScaledKernel):
            return None
        if self.speed_input:
            return speed_train_data(self.kernel, model.covar_module, Xs)
        return self.kernel.train_distances(Xs)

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
            xc = Xs[i : i + _PREDICT_CHUNK]
            Ks, prior = self._cross(xc)  # (mc, n), (mc,)
            mean[i : i + xc.shape[0]] = Ks @ self._alpha
            if self.speed_input:
                mean[i : i + xc.shape[0]] += self._slope * xc[:, -1]
            V = _lower_times(self._Linv, Ks)  # (n, mc)
            var_f[i : i + xc.shape[0]] = prior - np.einsum("ij,ij->j", V, V)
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
        scale2 = self._y_std**2
        return predictive_distribution(
            mean_s * self._y_std + self._y_mean,
            np.maximum(var_s, 0.0) * scale2,
            self._noise_value * scale2,
            self.target_transform,
        )

    # -- state --------------------------------------------------------------------------------------

    def info(self) -> dict:
        """Scalars to log: kernel (name), outputscale, lengthscale (mean over dimensions if ARD), noise
        (standardised units), rq_alpha (rational quadratic only), lml (total exact log marginal
        likelihood of the standardised training targets at the optimum, nats, not per sample), n_train,
        n_features, max_cholesky_size, iterations, optimise_seconds, fit_seconds, target_transform,
        jitter (absolute, added to the diagonal of the cached factor) and jitter_escalations; and the
        optimiser's end at the kept start (:func:`~tcp.gp.optimise.optimiser_status`): converged, optimizer_success,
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
    def unfitted_like(cls, state: dict) -> "ExactGPRegressor":
        """An unfitted regressor with the kernel and settings of a :meth:`get_state` document (what a refit on
        other data starts from: :mod:`tcp.online.learner`). KeyError for a document that lacks them."""
        kernel_cls = resolve_class(state["kernel"]["class"], "kernel", "build")
        return cls(kernel=kernel_cls(**state["kernel"]["config"]), **state["config"])

    @classmethod
    def from_state(cls, state: dict) -> "ExactGPRegressor":
        """Rebuild a fitted regressor from :meth:`get_state` without refitting (the posterior is cached
        again from the saved training data and hyperparameters: one Cholesky factorisation)."""
        try:
            self = cls.unfitted_like(state)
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
            raise ValueError(
                f"exact GP state field 'params' must be a mapping of named arrays, got {type(params).__name__}"
            )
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


def _load_warm(model, warm: dict) -> None:
    """Set ``model``'s parameters (not its buffers) to those of ``warm`` (name -> array), checked by name and shape.

    Raises
    ------
    ValueError
        A parameter of the model missing from ``warm``, or of another shape.
    """
    params = dict(model.named_parameters())
    missing = sorted(set(params) - set(warm))
    if missing:
        raise ValueError(f"warm start lacks the parameter(s) {missing}")
    with torch.no_grad():
        for name, p in params.items():
            value = torch.as_tensor(np.asarray(warm[name]), dtype=_DTYPE)
            if value.shape != p.shape:
                raise ValueError(
                    f"warm start parameter {name!r} has shape {tuple(value.shape)}, expected {tuple(p.shape)}"
                )
            p.copy_(value)


def _check_state_arrays(X, y, x_mean, x_std, y_mean, y_std) -> None:
    """ValueError unless a saved GP's training arrays agree: X (n, d) with n >= 1, y (n,), x_mean and x_std
    (d,), all finite, the standard deviations > 0."""
    if X.ndim != 2 or X.shape[0] < 1 or X.shape[1] < 1:
        raise ValueError(f"GP state 'X_train' must have shape (n, d) with n, d >= 1, got {X.shape}")
    n, d = X.shape
    for name, a, shape in (("y_train", y, (n,)), ("x_mean", x_mean, (d,)), ("x_std", x_std, (d,))):
        if a.shape != shape:
            raise ValueError(f"GP state {name!r} must have shape {shape} to match X_train {X.shape}, got {a.shape}")
    for name, a in (
        ("X_train", X),
        ("y_train", y),
        ("x_mean", x_mean),
        ("x_std", x_std),
        ("y_mean", y_mean),
        ("y_std", y_std),
    ):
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
