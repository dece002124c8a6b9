"""Motion features: an acceleration segment -> the traversability cost target (SPEC §6, eq. 3.14).

Contract (every ``motion`` stage)
---------------------------------
``stage(segment, fs)`` takes the vertical acceleration of one segment, ``(K,) float64`` in g, and the
sampling rate in Hz, and returns one finite float. ``stage.unit`` names the unit of the result.
Raises ``ValueError`` for an empty segment or non-finite values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from tcp.stages import StageSpec


class Motion(Protocol):
    unit: str

    def __call__(self, segment: np.ndarray, fs: float) -> float: ...


def _check_segment(segment):
    a = np.asarray(segment, dtype=np.float64)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"motion segment must be a non-empty 1-D array of accelerations in g, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"motion segment holds {int((~np.isfinite(a)).sum())} non-finite value(s)")
    return a


class AmplitudeDistance:
    """Peak-to-peak vertical acceleration, max - min (thesis eq. 3.14)."""

    unit = "g"

    def __call__(self, segment, fs):
        a = _check_segment(segment)
        return float(a.max() - a.min())


class Rms:
    """Root mean square of the segment with its mean (gravity and bias) removed."""

    unit = "g"

    def __call__(self, segment, fs):
        a = _check_segment(segment)
        return float(np.sqrt(np.mean((a - a.mean()) ** 2)))


@dataclass
class AmplitudeConfig:
    _target_: str = "tcp.stages.motion.AmplitudeDistance"


@dataclass
class RmsConfig:
    _target_: str = "tcp.stages.motion.Rms"


def stage_specs():
    return [
        StageSpec("motion", "amplitude", AmplitudeConfig, "peak-to-peak vertical acceleration (eq. 3.14), g"),
        StageSpec("motion", "rms", RmsConfig, "RMS of the mean-removed vertical acceleration, g"),
    ]
