"""What the two GPyTorch regressors (:class:`tcp.gp.exact.ExactGPRegressor`, :class:`tcp.gp.svgp.SvgpRegressor`)
share once fitted: the noise and hyperparameters they report, the not-fitted check and the head of their
saved state."""

from __future__ import annotations

from typing import Any

import numpy as np

from tcp.gp.kernels import _kernel_info


class FittedGP:
    """Mixin of a GPyTorch regressor: the class sets ``kernel``, ``_model`` and ``_likelihood`` (None until
    ``fit`` or ``from_state``) and defines ``_config()``."""

    kernel: Any  # a kernel object with build(d) and get_config() (tcp.gp.kernels.ScaledKernel, or a plugin's)
    _model: Any  # the GPyTorch model (GPyTorch has no type information), None until fit or from_state
    _likelihood: Any  # its GaussianLikelihood
    _x_std: np.ndarray  # (d,) the training inputs' standardisation
    _y_std: float  # the fitted target's standardisation

    def _config(self) -> dict:
        """The regressor's constructor arguments (each class defines its own)."""
        raise NotImplementedError(f"{type(self).__name__} defines no _config()")

    def _noise(self) -> float:
        return float(self._likelihood.noise.detach().reshape(()))

    def _hyper_info(self) -> dict:
        """The kernel's hyperparameters (:func:`~tcp.gp.kernels._kernel_info`) and the noise; a speed-aware GP's
        speed length scale also in m/s, ``speed_lengthscale_mps = l_v * sd(v)`` (the training speeds' sd), and
        its prior mean's slope (:class:`~tcp.gp.kernels.SpeedTrendMean`): ``speed_slope`` (standardised
        units) and ``speed_slope_per_mps = a sd(z) / sd(v)``, in fitted-target units (g, or log g) per m/s;
        ``speed_one_speed``: the training speeds were taken as one (:data:`~tcp.gp.predictive.SPEED_SD_MIN`)."""
        out = {**_kernel_info(self.kernel, self._model.covar_module), "noise": self._noise()}
        if "speed_lengthscale" in out:
            out["speed_lengthscale_mps"] = out["speed_lengthscale"] * float(self._x_std[-1])
            lo, hi = self._model.covar_module.base_kernel.speed_range.tolist()
            out["speed_one_speed"] = lo == hi == 0.0  # the training speeds' sd was below SPEED_SD_MIN
        slope = getattr(self._model.mean_module, "slope", None)
        if slope is not None:
            out["speed_slope"] = float(slope.detach().reshape(()))
            out["speed_slope_per_mps"] = out["speed_slope"] * self._y_std / float(self._x_std[-1])
        return out

    def _require_fitted(self) -> None:
        if self._model is None:
            raise RuntimeError(f"{type(self).__name__} is not fitted: call fit(X, y) or from_state(state) first")

    def _state_head(self) -> dict:
        """The first fields of ``get_state()``: the regressor's and the kernel's class (what ``from_state``
        resolves through the registry), their configs, and the model's parameters as numpy arrays."""
        return {
            "class": f"{type(self).__module__}.{type(self).__qualname__}",
            "config": self._config(),
            "kernel": {
                "class": f"{type(self.kernel).__module__}.{type(self.kernel).__qualname__}",
                "config": dict(self.kernel.get_config()),
            },
            "params": {k: v.detach().numpy().copy() for k, v in self._model.state_dict().items()},
        }
