"""Speed as a model input (``features.speed=true``): the record a speed-aware model keeps and the check of a
planned speed (issue 17).

With ``features.speed=true`` the experiment appends each sample's window speed (m/s, raw:
:attr:`tcp.data.samples.Samples.speed`) as the **last** column of ``X``, named :data:`SPEED_FEATURE`, for
every model that sees ``X`` (the TNUD classes' GPs, the pooled no-TNUD GP, the truth-feature reference).
The model file then records :class:`SpeedInput` under the metadata key :data:`META_KEY`: that the model
needs a speed, and the range of speeds it was fitted on. Prediction (``tcp predict --speed``,
``Predictor(image, speed=)``, the served model's ``speed`` column) appends the planned speed the same way;
a speed outside the training range is still predicted and flagged ``speed_extrapolation``.

A model without the record (trained with ``features.speed=false``, or by a tcp before issue 17) is
*speed-blind*: given a speed it refuses it (:func:`check_speed`), since it would silently answer the
same cost at any speed.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from tcp.core.contracts import META_SPEED
from tcp.core.errors import InputError

SPEED_FEATURE = "speed"
"""The name of the speed column, the last of a speed-aware model's ``feature_names``."""
META_KEY = META_SPEED
"""The model metadata key of :class:`SpeedInput` (absent: a speed-blind model; :data:`tcp.core.contracts.META_SPEED`)."""
UNIT = "m/s"


@dataclass(frozen=True)
class SpeedInput:
    """What a speed-aware model knows of speed: the range of window speeds it was fitted on.

    Attributes
    ----------
    low, high : float
        The smallest and largest training speed, m/s (``low <= high``, both finite and > 0).
    n : int
        Training samples the range is taken over.
    """

    low: float
    high: float
    n: int

    @classmethod
    def from_speeds(cls, speeds) -> "SpeedInput":
        """The record of the training speeds ``speeds`` ((n,) float, m/s; every one finite and > 0).

        Raises
        ------
        ValueError
            No speed, or one not finite or not > 0 (the experiment refuses a NaN speed before, naming its frame).
        """
        v = np.asarray(speeds, dtype=np.float64).ravel()
        if v.size == 0:
            raise ValueError("no training speed: a speed-aware model needs at least one training sample")
        if not (np.all(np.isfinite(v)) and np.all(v > 0)):
            bad = v[~(np.isfinite(v) & (v > 0))][0]
            raise ValueError(f"training speeds must be finite and > 0 m/s, got {bad!r}")
        return cls(low=float(v.min()), high=float(v.max()), n=int(v.size))

    def to_meta(self) -> dict:
        """The JSON record kept in the model file (``meta["speed_input"]``)."""
        return {
            "feature": SPEED_FEATURE,
            "unit": UNIT,
            "train_min": self.low,
            "train_max": self.high,
            "n_train": self.n,
        }

    @classmethod
    def from_meta(cls, meta: dict, source) -> "SpeedInput | None":
        """The record of a model's metadata, or None for a speed-blind model (no :data:`META_KEY`).

        Raises
        ------
        InputError
            The record is not one :meth:`to_meta` writes (naming ``source`` and the field).
        """
        rec = (meta or {}).get(META_KEY)
        if rec is None:
            return None
        if not isinstance(rec, dict):
            raise InputError(source, f"model metadata {META_KEY!r} must be a mapping, got {rec!r}")
        if rec.get("feature") != SPEED_FEATURE or rec.get("unit") != UNIT:
            raise InputError(
                source,
                f"model metadata {META_KEY!r} must have feature {SPEED_FEATURE!r} and unit "
                f"{UNIT!r}, got {rec.get('feature')!r} and {rec.get('unit')!r}",
            )
        try:
            out = cls(low=float(rec["train_min"]), high=float(rec["train_max"]), n=int(rec["n_train"]))
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(
                source,
                f"model metadata {META_KEY!r} lacks a valid {e}: expected train_min, train_max (m/s) and n_train",
            ) from None
        if not (math.isfinite(out.low) and math.isfinite(out.high) and 0 < out.low <= out.high and out.n >= 1):
            raise InputError(
                source,
                f"model metadata {META_KEY!r}: training speed range [{out.low}, {out.high}] m/s "
                f"over {out.n} samples is not a range of speeds > 0",
            )
        return out

    def extrapolates(self, speed: float) -> bool:
        """Whether ``speed`` (m/s) lies outside the training range ``[low, high]`` (its ends are inside)."""
        return bool(speed < self.low or speed > self.high)

    def describe(self) -> str:
        return f"trained on {self.low:.3g}-{self.high:.3g} {UNIT}"


def planned_speed(value, where, option: str = "speed=") -> float:
    """A planned speed as a float, m/s: finite and > 0.

    Parameters
    ----------
    value : real number (not a bool, not a string)
    where : str
        What to name in the error (the model file, a request row).
    option : str
        How the caller sets the speed (``--speed``, ``speed=``, ``column 'speed'``), for the message.

    Raises
    ------
    InputError
        ``<where>: <option> must be a finite speed > 0 in m/s, got ...``.
    """
    real = isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
    v = float(value) if real else float("nan")
    if not (math.isfinite(v) and v > 0):
        raise InputError(where, f"{option} must be a finite speed > 0 in {UNIT}, got {value!r}")
    return v


def check_speed(record: "SpeedInput | None", speed, where, option: str = "speed=") -> tuple:
    """The planned speed a model is asked at, checked against what the model takes.

    Parameters
    ----------
    record : SpeedInput or None
        The model's (None: a speed-blind model).
    speed : number or None
        The planned speed, m/s; None: none given.
    where : str
        The model file or request row, for the message.
    option : str
        How the speed is set by this caller (``--speed``, ``speed=``, ``column 'speed'``).

    Returns
    -------
    (float or None, bool or None)
        The speed and whether it extrapolates beyond the training range; ``(None, None)`` for a speed-blind
        model asked without a speed.

    Raises
    ------
    InputError
        A speed-aware model asked without a speed (naming ``option``); a speed-blind model given one; a speed
        that is not a finite number > 0.
    """
    if record is None:
        if speed is None:
            return None, None
        raise InputError(
            where,
            f"{option} was given ({speed!r}) but this model was trained without speed "
            "(features.speed=false): it predicts the same cost at every speed; leave the speed "
            "out, or train with features.speed=true",
        )
    if speed is None:
        raise InputError(
            where,
            f"this model takes the planned speed as an input (trained with features.speed=true, "
            f"{record.describe()}): give it with {option} (m/s)",
        )
    v = planned_speed(speed, where, option)
    return v, record.extrapolates(v)


def append_speed(X, speed) -> np.ndarray:
    """``X`` (n, d) with the speed as one more, last, column: (n, d + 1) float64.

    Parameters
    ----------
    X : (n, d) array
    speed : float or (n,) array
        m/s; a scalar is the speed of every row (a planned speed).
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2:
        raise ValueError(f"features must have shape (n, d), got shape {X.shape}")
    s = np.broadcast_to(np.asarray(speed, dtype=np.float64), (X.shape[0],))
    return np.column_stack([X, s])
