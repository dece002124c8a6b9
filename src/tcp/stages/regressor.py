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
    mean: np.ndarray
    std_f: np.ndarray
    std_y: np.ndarray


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
from typing import Any

import gpytorch
import torch

from tcp.stages import StageSpec

_DTYPE = torch.float64
_PREDICT_CHUNK = 2048  # test rows per GPyTorch call: bounds the (m, n) test-train covariance in memory


# ---- kernels (Hydra group regressor/kernel, stage kind "kernel") ----------------------------------


class ScaledKernel:
    """A stationary base kernel times an output scale: ``k(x, x') = sigma^2 * r(|x - x'| / lambda)``.

    Subclasses set ``name`` and implement :meth:`base`; :meth:`build` wraps the base kernel in
    ``gpytorch.kernels.ScaleKernel``. Adding a kernel is a subclass, a config dataclass and a
    :class:`~tcp.stages.StageSpec` (see ``Matern52Kernel``).

    Parameters
    ----------
    ard : bool
        One length scale per input dimension (automatic relevance determination) instead of one shared.
    """

    name: str = ""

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

    def __repr__(self):
        return f"{type(self).__name__}(ard={self.ard})"


class RbfKernel(ScaledKernel):
    """Squared exponential, ``sigma^2 exp(-|x - x'|^2 / (2 lambda^2))`` (thesis eq. 3.21)."""

    name = "rbf"

    def base(self, d):
        return gpytorch.kernels.RBFKernel(ard_num_dims=self._ard_dims(d))


class MaternKernel(ScaledKernel):
    """Matern kernel of smoothness ``nu`` (a class attribute: 0.5, 1.5 or 2.5) with output scale."""

    nu: float = 2.5

    def base(self, d):
        return gpytorch.kernels.MaternKernel(nu=self.nu, ard_num_dims=self._ard_dims(d))


class Matern52Kernel(MaternKernel):
    """Matern nu = 5/2 with output scale."""

    name = "matern52"
    nu = 2.5


@dataclass
class RbfKernelConfig:
    _target_: str = "tcp.stages.regressor.RbfKernel"
    ard: bool = False


@dataclass
class Matern52KernelConfig:
    _target_: str = "tcp.stages.regressor.Matern52Kernel"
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


class _GaussianLML(torch.autograd.Function):
    """Exact log marginal likelihood ``log N(y | 0, K)`` by Cholesky, with the analytic gradient
    ``dL/dK = (alpha alpha^T - K^{-1}) / 2`` (Rasmussen & Williams eq. 5.9).

    Autograd through ``torch.linalg.cholesky`` costs about ten Cholesky factorisations; this costs two
    (the factorisation and ``cholesky_inverse``). The kernel's own graph (O(n^2 d)) is left to autograd.
    """

    @staticmethod
    def forward(ctx, K, y):
        L, info = torch.linalg.cholesky_ex(K)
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
        G = torch.outer(alpha, alpha)
        G.sub_(torch.cholesky_inverse(L))
        G.mul_(0.5 * grad)
        return G, None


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
    """The ``_target_`` of every stage of ``kind`` declared through the ``tcp.stages`` entry points."""
    from importlib.metadata import entry_points

    targets = set()
    for ep in entry_points(group="tcp.stages"):
        try:
            specs = ep.load()()
        except Exception:  # a broken plugin must not stop resolving the stages of another
            continue
        for spec in specs:
            if spec.kind == kind:
                targets.add(spec.config.__dataclass_fields__["_target_"].default)
    return targets


def resolve_class(dotted: str, kind: str, required: str):
    """Import the class named ``package.module.Name`` read from a saved state, after checking it.

    Only tcp's own modules and the registered stages of ``kind`` are imported (a state file must not
    make us import an arbitrary module); the class must have the attribute ``required``.
    """
    dotted = str(dotted)
    module, _, attr = dotted.rpartition(".")
    if not (module == "tcp" or module.startswith("tcp.") or dotted in registered_targets(kind)):
        raise ValueError(f"{kind} class {dotted!r} is neither in tcp nor a registered {kind} stage")
    try:
        obj = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"cannot import {kind} class {dotted!r}: {e}") from None
    if not callable(getattr(obj, required, None)):
        raise ValueError(f"{kind} class {dotted!r} has no {required}()")
    return obj


class ExactGPRegressor:
    """Exact Gaussian-process regression (SPEC §7, thesis eq. 3.18-3.27), GPyTorch, float64.

    Inputs are standardised per feature and the target is standardised, both on the training set. The
    hyperparameters ``theta = (sigma^2, lambda, sigma_n^2)`` (output scale, length scale(s), noise)
    maximise the exact log marginal likelihood (L-BFGS, strong-Wolfe line search), which is computed by
    Cholesky; prediction goes through the GPyTorch ``ExactGP`` under
    ``gpytorch.settings.max_cholesky_size(max_cholesky_size)`` and ``fast_pred_var(False)``, so it too
    is an exact Cholesky solve (GPyTorch's default switches to conjugate gradients above 800 points).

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

    Notes
    -----
    A constant target (zero standard deviation) raises ``ValueError``: the marginal likelihood of a
    constant is unbounded (sigma^2 -> 0, sigma_n^2 -> min_noise), so any fitted GP would be arbitrary.
    A constant *feature* is left at 0 after standardisation (its std is taken as 1) and has no effect.
    """

    OPTIMIZERS = ("lbfgs",)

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
    ):
        if kernel is None:
            kernel = RbfKernel()
        if not callable(getattr(kernel, "build", None)):
            raise ValueError(f"kernel must be a kernel object with build(d) (e.g. RbfKernel()), got {kernel!r}")
        if optimizer not in self.OPTIMIZERS:
            raise ValueError(f"optimizer {optimizer!r} is unknown; allowed: {list(self.OPTIMIZERS)}")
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
        self._model = None
        self._info = {}

    # -- configuration ------------------------------------------------------------------------------

    def _config(self):
        return {"max_cholesky_size": self.max_cholesky_size, "optimizer": self.optimizer,
                "max_iter": self.max_iter, "restarts": self.restarts, "seed": self.seed,
                "min_noise": self.min_noise, "min_samples": self.min_samples}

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
        model = _GPModel(Xs, ys, likelihood, self.kernel.build(Xs.shape[1])).to(_DTYPE)
        return model, likelihood

    # -- fitting ------------------------------------------------------------------------------------

    def fit(self, X, y):
        """Standardise, maximise the exact LML, and keep the posterior. Returns ``self``.

        Parameters
        ----------
        X : (n, d) array_like of float
        y : (n,) array_like of float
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
        y_std = float(y.std())
        if not y_std > 1e-12 * max(1.0, abs(float(y.mean()))):
            raise ValueError(f"y is constant (all {n} values = {y[0]!r}); a GP cannot be fitted to a constant target")
        x_mean = X.mean(axis=0)
        x_std = X.std(axis=0)
        x_std = np.where(x_std > 0, x_std, 1.0)
        self._x_mean, self._x_std = x_mean, x_std
        self._y_mean, self._y_std = float(y.mean()), y_std
        self._X, self._y = X.copy(), y.copy()
        Xs, ys = self._standardised()
        model, likelihood = self._build(Xs, ys)

        starts = [self._default_start(d)]
        gen = torch.Generator().manual_seed(self.seed)
        for _ in range(self.restarts):
            starts.append(self._random_start(d, gen))
        best = None
        iterations = 0
        for start in starts:
            self._set_hypers(model, likelihood, start)
            lml, its = self._optimise(model, likelihood, Xs, ys)
            iterations += its
            if math.isfinite(lml) and (best is None or lml > best[0]):
                best = (lml, {k: v.detach().clone() for k, v in model.state_dict().items()})
        if best is None:
            raise RuntimeError("exact GP: the marginal likelihood was not finite at any start")
        model.load_state_dict(best[1])
        self._model, self._likelihood = model, likelihood
        self._model.eval()
        self._likelihood.eval()
        self._info = self._hyper_info()
        self._info.update(lml=float(best[0]), n_train=n, n_features=d, max_cholesky_size=self.max_cholesky_size,
                          iterations=iterations, fit_seconds=time.perf_counter() - t0)
        return self

    def _standardised(self):
        Xs = torch.as_tensor((self._X - self._x_mean) / self._x_std, dtype=_DTYPE)
        ys = torch.as_tensor((self._y - self._y_mean) / self._y_std, dtype=_DTYPE)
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
        model.covar_module.outputscale = start["outputscale"]
        base = model.covar_module.base_kernel
        base.lengthscale = torch.full_like(base.lengthscale, start["lengthscale"])
        likelihood.noise = max(start["noise"], 10 * self.min_noise)

    def _lml(self, model, likelihood, Xs, ys):
        with self._settings():
            K = model.covar_module(Xs).to_dense()
        noise = likelihood.noise.reshape(())
        K = K + torch.diag_embed(noise.expand(K.shape[0]))
        return _GaussianLML.apply(K, ys)

    def _optimise(self, model, likelihood, Xs, ys):
        model.train()
        likelihood.train()
        params = [p for p in list(model.parameters()) if p.requires_grad]
        opt = torch.optim.LBFGS(params, lr=1.0, max_iter=self.max_iter, line_search_fn="strong_wolfe",
                                tolerance_grad=1e-6, tolerance_change=1e-10, history_size=20)
        n = ys.shape[0]

        def closure():
            opt.zero_grad()
            lml = self._lml(model, likelihood, Xs, ys)
            if not torch.isfinite(lml):
                # outside the positive-definite region: report a huge loss so the line search backs off
                for p in params:
                    p.grad = torch.zeros_like(p)
                return torch.tensor(1e10, dtype=_DTYPE)
            loss = -lml / n
            loss.backward()
            return loss

        opt.step(closure)
        its = int(opt.state[opt._params[0]].get("n_iter", 0))
        with torch.no_grad():
            lml = float(self._lml(model, likelihood, Xs, ys))
        return lml, its

    @torch.no_grad()
    def _hyper_info(self):
        ck = self._model.covar_module
        return {"outputscale": float(ck.outputscale), "lengthscale": float(ck.base_kernel.lengthscale.mean()),
                "noise": float(self._likelihood.noise.reshape(()))}

    # -- prediction ---------------------------------------------------------------------------------

    def _require_fitted(self):
        if self._model is None:
            raise RuntimeError("ExactGPRegressor is not fitted: call fit(X, y) or from_state(state) first")

    def predict(self, X) -> Prediction:
        """Posterior predictive mean and standard deviations (eq. 3.26, 3.27) in target units.

        Parameters
        ----------
        X : (m, d) array_like of float

        Returns
        -------
        Prediction
            ``mean``, ``std_f`` (latent f) and ``std_y`` (with the noise), each ``(m,)`` float64.
        """
        self._require_fitted()
        X = _check_X(X)
        if X.shape[1] != self._X.shape[1]:
            raise ValueError(f"X has {X.shape[1]} features, the regressor was fitted on {self._X.shape[1]}")
        m = X.shape[0]
        mean = np.empty(m)
        var_f = np.empty(m)
        Xs = torch.as_tensor((X - self._x_mean) / self._x_std, dtype=_DTYPE)
        with torch.no_grad(), self._settings(), warnings.catch_warnings():
            # predicting at the training inputs (training residuals) is intended here
            warnings.simplefilter("ignore", gpytorch.utils.warnings.GPInputWarning)
            for i in range(0, m, _PREDICT_CHUNK):
                post = self._model(Xs[i:i + _PREDICT_CHUNK])
                mean[i:i + _PREDICT_CHUNK] = post.mean.numpy()
                var_f[i:i + _PREDICT_CHUNK] = post.variance.numpy()
            noise = float(self._likelihood.noise.reshape(()))
        var_f = np.maximum(var_f, 0.0)
        return Prediction(
            mean=mean * self._y_std + self._y_mean,
            std_f=np.sqrt(var_f) * self._y_std,
            std_y=np.sqrt(var_f + noise) * self._y_std,
        )

    # -- state --------------------------------------------------------------------------------------

    def info(self) -> dict:
        """Scalars to log: outputscale, lengthscale (mean over dimensions if ARD), noise (standardised
        units), lml (total exact log marginal likelihood of the standardised training targets at the
        optimum, nats, not per sample), n_train, n_features, max_cholesky_size, iterations, fit_seconds."""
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
        """Rebuild a fitted regressor from :meth:`get_state` without refitting."""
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
        Xs, ys = self._standardised()
        model, likelihood = self._build(Xs, ys)
        model.load_state_dict({k: torch.as_tensor(np.asarray(v), dtype=_DTYPE) for k, v in params.items()})
        model.eval()
        likelihood.eval()
        self._model, self._likelihood = model, likelihood
        self._info = info or {**self._hyper_info(), "n_train": self._X.shape[0]}
        return self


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


def stage_specs():
    return [
        StageSpec("regressor", "exact_gp", ExactGPConfig,
                  "exact GP (GPyTorch, float64, Cholesky), hyperparameters by maximum marginal likelihood"),
        StageSpec("kernel", "rbf", RbfKernelConfig, "squared exponential with output scale (eq. 3.21)"),
        StageSpec("kernel", "matern52", Matern52KernelConfig, "Matern 5/2 with output scale"),
    ]
