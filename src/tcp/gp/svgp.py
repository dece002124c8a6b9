"""The sparse variational GP regressor (Hensman et al. 2013): :class:`SvgpRegressor` and its config.

For training sets past exact scale: learned inducing points, natural-gradient steps on the variational
distribution and Adam on the hyperparameters, on minibatches (GPyTorch ``ApproximateGP``). Same contract
(:class:`tcp.stages.regressor.Regressor`) and standardisation as :class:`tcp.gp.exact.ExactGPRegressor`.
"""

from __future__ import annotations

import math
import time
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

import gpytorch
import numpy as np
import torch

from tcp.gp.fitted import FittedGP
from tcp.gp.kernels import _DTYPE, RbfKernel, _built_kernel, check_kernel, _speed_mean, _speed_start, _start_hypers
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


class _SvgpModel(gpytorch.models.ApproximateGP):
    """SVGP (Hensman et al. 2013), zero-mean unless ``mean_module`` is given (a speed-aware GP's slope in
    speed, :class:`~tcp.gp.kernels.SpeedTrendMean`): ``M`` learned inducing points, a full-covariance
    natural-parameter variational distribution (for natural-gradient steps), whitened strategy."""

    def __init__(self, inducing_points, covar_module, mean_module=None):
        q = gpytorch.variational.NaturalVariationalDistribution(inducing_points.shape[0]).to(_DTYPE)
        strategy = gpytorch.variational.VariationalStrategy(self, inducing_points, q, learn_inducing_locations=True)
        super().__init__(strategy)
        self.mean_module = gpytorch.means.ZeroMean() if mean_module is None else mean_module
        self.covar_module = covar_module

    def forward(self, x):
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


@torch.no_grad()
def _keep_inducing_speeds_inside(model) -> None:
    """Project a speed-aware SVGP's inducing inputs back into the training speeds after an Adam step. Past
    them :class:`~tcp.gp.kernels.SpeedProductKernel` is flat in speed for every training window; an inducing
    input out there would carry speed variation past the edge, and the prediction there would no longer be
    the edge's plus the mean's slope."""
    z = model.variational_strategy.inducing_points
    lo, hi = model.covar_module.base_kernel.speed_range
    z[:, -1].clamp_(lo, hi)


class SvgpRegressor(FittedGP):
    """Sparse variational GP regression past exact scale (GPyTorch ``ApproximateGP``), float64.

    Same contract and the same standardisation as :class:`~tcp.gp.exact.ExactGPRegressor`. ``num_inducing``
    inducing inputs start at a seeded random subset of the training inputs and are learned; the variational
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
    speed_input : bool
        ``X``'s last column is the window speed in m/s (raw, > 0): the kernel is
        :class:`~tcp.gp.kernels.SpeedProductKernel` over the configured kernel on the other columns, as in
        :class:`~tcp.gp.exact.ExactGPRegressor` (same data-driven speed starts, same ``info()`` keys).
    """

    def __init__(
        self,
        kernel: Any = None,
        num_inducing: int = 512,
        batch_size: int = 1024,
        epochs: int = 20,
        lr: float = 0.01,
        ngd_lr: float = 0.1,
        seed: int = 0,
        min_noise: float = 1e-4,
        min_samples: int = 3,
        target_transform: str = "none",
        progress: bool = False,
        speed_input: bool = False,
    ):
        if kernel is None:
            kernel = RbfKernel()
        check_kernel(kernel)
        if target_transform not in TARGET_TRANSFORMS:
            raise ValueError(f"target_transform {target_transform!r} is unknown; allowed: {list(TARGET_TRANSFORMS)}")
        for key, value, low in (
            ("num_inducing", num_inducing, 1),
            ("batch_size", batch_size, 1),
            ("epochs", epochs, 1),
            ("min_samples", min_samples, 1),
        ):
            if int(value) < low:
                raise ValueError(f"{key} must be >= {low}, got {value}")
        for key, rate in (("lr", lr), ("ngd_lr", ngd_lr), ("min_noise", min_noise)):
            if not float(rate) > 0:
                raise ValueError(f"{key} must be > 0, got {rate}")
        self.kernel = kernel
        self.num_inducing, self.batch_size, self.epochs = int(num_inducing), int(batch_size), int(epochs)
        self.lr, self.ngd_lr, self.seed = float(lr), float(ngd_lr), int(seed)
        self.min_noise, self.min_samples = float(min_noise), int(min_samples)
        self.target_transform = str(target_transform)
        self.progress = bool(progress)
        self.speed_input = bool(speed_input)
        self._model = None
        self._info: dict = {}

    def _config(self):
        return {
            "num_inducing": self.num_inducing,
            "batch_size": self.batch_size,
            "epochs": self.epochs,
            "lr": self.lr,
            "ngd_lr": self.ngd_lr,
            "seed": self.seed,
            "min_noise": self.min_noise,
            "min_samples": self.min_samples,
            "target_transform": self.target_transform,
            "speed_input": self.speed_input,
        }

    def _build(self, inducing, speeds=None):
        """The model and likelihood; ``speeds``, the standardised training speeds, set a speed-aware kernel's
        training range (a saved state carries it instead)."""
        likelihood = gpytorch.likelihoods.GaussianLikelihood(
            noise_constraint=gpytorch.constraints.GreaterThan(self.min_noise)
        ).to(_DTYPE)
        covar = _built_kernel(self.kernel, inducing.shape[1], self.speed_input, speeds)
        model = _SvgpModel(inducing, covar, _speed_mean(self.speed_input)).to(_DTYPE)
        return model, likelihood

    @staticmethod
    def _settings():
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
        _check_speed(X, self.speed_input)
        self._x_mean, self._x_std = _feature_scale(X, self.speed_input)
        self._y_mean, self._y_std = float(z.mean()), z_std
        self._d = d
        Xs = torch.as_tensor(_standardised_training_X(X, self._x_mean, self._x_std, self.speed_input), dtype=_DTYPE)
        ys = torch.as_tensor((z - self._y_mean) / self._y_std, dtype=_DTYPE)
        gen = torch.Generator().manual_seed(self.seed)
        m = min(self.num_inducing, n)
        inducing = Xs[torch.randperm(n, generator=gen)[:m]].clone()
        model, likelihood = self._build(inducing, Xs[:, -1] if self.speed_input else None)
        speed = _speed_start(Xs, ys) if self.speed_input else {}
        _start_hypers(model.covar_module, 1.0, math.sqrt(d - self.speed_input), speed.get("speed_lengthscale"))
        if self.speed_input:
            model.mean_module.slope = speed["slope"]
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
            from tqdm.auto import tqdm  # deferred: only a progress bar needs it (tqdm.auto probes for IPython)

            epochs = tqdm(epochs, desc="svgp", unit="epoch")
        # GPyTorch initialises the variational distribution with torch's global RNG: seed a fork of it
        with self._settings(), torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            for _ in epochs:
                order = torch.randperm(n, generator=gen)
                total = 0.0
                for i in range(0, n, batch):
                    idx = order[i : i + batch]
                    ngd.zero_grad()
                    adam.zero_grad()
                    loss = -elbo(model(Xs[idx]), ys[idx])
                    loss.backward()
                    ngd.step()
                    adam.step()
                    if self.speed_input:
                        _keep_inducing_speeds_inside(model)
                    total += float(loss.detach()) * idx.shape[0]
                    steps += 1
                previous_elbo, epoch_elbo = epoch_elbo, -total / n
                if not math.isfinite(epoch_elbo):
                    raise RuntimeError(f"SVGP: the ELBO became non-finite after {steps} steps; lower lr / ngd_lr")
        model.eval()
        likelihood.eval()
        self._model, self._likelihood = model, likelihood
        self._info = self._hyper_info()
        self._info.update(
            elbo_per_sample=epoch_elbo,
            elbo_last_change=epoch_elbo - previous_elbo,
            n_train=n,
            n_features=d,
            num_inducing=m,
            steps=steps,
            fit_seconds=time.perf_counter() - t0,
            target_transform=self.target_transform,
        )
        return self

    @torch.no_grad()
    def latent(self, X):
        """Approximate posterior mean and variance of the latent ``f`` in standardised target units."""
        self._require_fitted()
        X = _check_X(X)
        if X.shape[1] != self._d:
            raise ValueError(f"X has {X.shape[1]} features, the regressor was fitted on {self._d}")
        Xs = torch.as_tensor((_check_speed(X, self.speed_input) - self._x_mean) / self._x_std, dtype=_DTYPE)
        mean, var = np.empty(X.shape[0]), np.empty(X.shape[0])
        with self._settings():
            for i in range(0, X.shape[0], _PREDICT_CHUNK):
                post = self._model(Xs[i : i + _PREDICT_CHUNK])
                mean[i : i + _PREDICT_CHUNK] = post.mean.numpy()
                var[i : i + _PREDICT_CHUNK] = post.variance.numpy()
        return mean, var

    def predict(self, X) -> Prediction:
        """Approximate posterior predictive distribution in target units (see :class:`Prediction`)."""
        mean_s, var_s = self.latent(X)
        scale2 = self._y_std**2
        return predictive_distribution(
            mean_s * self._y_std + self._y_mean,
            np.maximum(var_s, 0.0) * scale2,
            self._noise() * scale2,
            self.target_transform,
        )

    def info(self) -> dict:
        """Scalars to log: kernel, outputscale, lengthscale, noise (standardised units), elbo_per_sample
        (last epoch's mean minibatch ELBO), elbo_last_change (its change over the last epoch; NaN after
        one epoch), n_train, n_features, num_inducing, steps, fit_seconds; with :attr:`speed_input` also
        speed_lengthscale, speed_slope (standardised units), speed_lengthscale_mps and speed_slope_per_mps, as
        :meth:`tcp.gp.exact.ExactGPRegressor.info`.

        The SVGP runs a fixed budget of ``epochs`` with no stopping test, so it reports no ``converged``
        flag: ``elbo_last_change`` shows whether the ELBO was still moving."""
        self._require_fitted()
        return dict(self._info)

    def get_state(self) -> dict:
        """Plain values and arrays: config, kernel, the model's and likelihood's parameters (inducing
        inputs and variational parameters included) and the standardisation; no training data."""
        self._require_fitted()
        return {
            **self._state_head(),
            "likelihood": {k: v.detach().numpy().copy() for k, v in self._likelihood.state_dict().items()},
            "x_mean": self._x_mean.copy(),
            "x_std": self._x_std.copy(),
            "y_mean": self._y_mean,
            "y_std": self._y_std,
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
    _target_: str = "tcp.gp.svgp.SvgpRegressor"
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
    speed_input: bool = False  # X's last column is the window speed (m/s): tcp.gp.kernels.SpeedProductKernel
