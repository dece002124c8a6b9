"""Motion features: an acceleration segment -> the traversability cost target (SPEC §6, eq. 3.14).

Contract (every ``motion`` stage)
---------------------------------
``stage(segment, fs)`` takes the vertical acceleration of one segment, ``(K,) float64`` in g, and the
sampling rate in Hz, and returns one finite float. ``stage.unit`` names the unit of the result.
Raises ``ValueError`` for an empty segment or non-finite values, and for a segment on which the
feature is undefined (a constant segment has no kurtosis, skewness or crest factor; a segment too short
for its frequency band has no band power); the message says what was expected and what was received.

Built-ins
---------
=============  ==============================================================  =======
name           value                                                           unit
=============  ==============================================================  =======
amplitude      max(a) - min(a), peak to peak (thesis eq. 3.14; the default)    g
rms            sqrt(mean((a - mean a)^2))                                      g
kurtosis       Fisher (excess) kurtosis m4 / m2^2 - 3, biased moments          1
skewness       m3 / m2^(3/2), biased moments                                   1
crest          max |a - mean a| / rms                                          1
band_power     integral of the PSD of a - mean a over [1, 30] Hz               g^2
=============  ==============================================================  =======

``m_k`` are central sample moments (divided by K, not K - 1), as ``scipy.stats.kurtosis`` /
``scipy.stats.skew`` with their defaults (``bias=True``). A normal distribution has kurtosis 0
(Fisher); ``kurtosis.fisher=false`` gives Pearson's m4 / m2^2 (normal: 3).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, fields
from typing import Protocol

import numpy as np

from tcp.stages import StageSpec


class Motion(Protocol):
    """The contract of a ``motion`` stage (the module docstring; checked at registration)."""

    unit: str

    def __call__(self, segment: np.ndarray, fs: float) -> float: ...


def _check_segment(segment):
    a = np.asarray(segment, dtype=np.float64)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"motion segment must be a non-empty 1-D array of accelerations in g, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"motion segment holds {int((~np.isfinite(a)).sum())} non-finite value(s)")
    return a


def _centred(segment, feature):
    """The segment minus its mean, and its biased variance m2 > 0 (else ValueError naming the feature)."""
    a = _check_segment(segment)
    d = a - a.mean()
    m2 = float(np.mean(d * d))
    # a constant segment (up to rounding of its values) has no shape: kurtosis, skewness, crest undefined
    scale = max(float(np.max(np.abs(a))), 1e-300)
    if m2 <= (64 * np.finfo(np.float64).eps * scale) ** 2:
        raise ValueError(
            f"{feature} is undefined for a constant segment ({a.size} samples, all {a[0]!r} g); expected some variation"
        )
    return d, m2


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


class Kurtosis:
    """Kurtosis of the segment from biased central moments, m4 / m2^2 (- 3 when ``fisher``).

    Parameters
    ----------
    fisher : bool
        True (default): excess kurtosis, 0 for a normal distribution, as ``scipy.stats.kurtosis``.
        False: Pearson's, 3 for a normal distribution. A sine gives -1.5 (Fisher) / 1.5 (Pearson).
    """

    def __init__(self, fisher: bool = True):
        self.fisher = bool(fisher)
        self.unit = "1"

    def __call__(self, segment, fs):
        d, m2 = _centred(segment, "kurtosis")
        k = float(np.mean(d**4) / m2**2)
        return k - 3.0 if self.fisher else k


class Skewness:
    """Skewness of the segment from biased central moments, m3 / m2^(3/2) (``scipy.stats.skew``)."""

    unit = "1"

    def __call__(self, segment, fs):
        d, m2 = _centred(segment, "skewness")
        return float(np.mean(d**3) / m2**1.5)


class CrestFactor:
    """Crest factor about the mean: max |a - mean(a)| / rms(a - mean(a)).

    The mean (gravity plus bias, about 1 g) is removed first, as for :class:`Rms`; otherwise the factor
    would measure gravity, not vibration. A sine gives sqrt(2); a square wave 1.
    """

    unit = "1"

    def __call__(self, segment, fs):
        d, m2 = _centred(segment, "crest factor")
        return float(np.max(np.abs(d)) / np.sqrt(m2))


class BandPower:
    """Power of the mean-removed segment between ``f_lo`` and ``f_hi`` Hz, in g^2.

    The one-sided power spectral density is the periodogram of the whole segment (``scipy.signal.
    periodogram``, density scaling, the given window; i.e. Welch's method with one window spanning the
    segment, since a 0.25 m segment holds only about 30-110 samples) of ``a - mean(a)``, integrated
    over the bins with ``f_lo <= f <= f_hi`` (rectangle rule, bin width fs/K). Density scaling divides
    by the window's energy, so the integral over all bins equals the variance of the (windowed) signal:
    a sine of amplitude A well inside the band gives A^2/2 (the window's leakage stays in the band).

    Parameters
    ----------
    f_lo, f_hi : float
        Band edges in Hz, 0 <= f_lo < f_hi; f_hi must not exceed the Nyquist frequency fs/2.
    window : str
        A ``scipy.signal.get_window`` name; ``"hann"`` (default) keeps a sine's leakage within a few bins.
    min_bins : int
        Fewest periodogram bins (spacing fs/K) that must lie in the band; a shorter segment raises
        ``ValueError``. Frequencies below the resolution fs/K cannot be separated: for a segment shorter
        than 1/f_lo seconds the effective lower edge is fs/K, not f_lo (at 100 Hz, a 32-sample segment
        resolves 3.1 Hz).
    """

    unit = "g^2"

    def __init__(self, f_lo: float = 1.0, f_hi: float = 30.0, window: str = "hann", min_bins: int = 2):
        f_lo, f_hi = float(f_lo), float(f_hi)
        if not (0.0 <= f_lo < f_hi and np.isfinite(f_hi)):
            raise ValueError(f"band_power needs 0 <= f_lo < f_hi, got f_lo={f_lo}, f_hi={f_hi}")
        if int(min_bins) < 1:
            raise ValueError(f"band_power.min_bins must be >= 1, got {min_bins}")
        from scipy.signal import get_window

        try:
            get_window(window, 8)
        except (ValueError, TypeError) as e:
            raise ValueError(
                f"band_power.window {window!r} is not a scipy.signal window (e.g. 'hann', 'boxcar', 'hamming'): {e}"
            ) from None
        self.f_lo, self.f_hi, self.window, self.min_bins = f_lo, f_hi, window, int(min_bins)

    def __call__(self, segment, fs):
        from scipy.signal import periodogram

        a = _check_segment(segment)
        fs = float(fs)
        if not (np.isfinite(fs) and fs > 0):
            raise ValueError(f"band_power needs a positive sampling rate, got fs={fs}")
        if self.f_hi > fs / 2:
            raise ValueError(
                f"band_power band [{self.f_lo:g}, {self.f_hi:g}] Hz exceeds the Nyquist frequency {fs / 2:g} Hz of fs={fs:g} Hz"
            )
        f, p = periodogram(a - a.mean(), fs=fs, window=self.window, scaling="density", detrend=False)
        inband = (f >= self.f_lo) & (f <= self.f_hi)
        n = int(inband.sum())
        if n < self.min_bins:
            need = int(np.ceil(self.min_bins * fs / (self.f_hi - self.f_lo)))
            raise ValueError(
                f"segment of {a.size} samples at {fs:g} Hz is too short for band_power [{self.f_lo:g}, {self.f_hi:g}] Hz: "
                f"{n} periodogram bin(s) of {fs / a.size:.3g} Hz in the band, expected at least {self.min_bins} "
                f"(about {need} samples or more)"
            )
        return float(np.sum(p[inband]) * (fs / a.size))


@dataclass
class AmplitudeConfig:
    _target_: str = "tcp.stages.motion.AmplitudeDistance"


@dataclass
class RmsConfig:
    _target_: str = "tcp.stages.motion.Rms"


@dataclass
class KurtosisConfig:
    _target_: str = "tcp.stages.motion.Kurtosis"
    fisher: bool = True


@dataclass
class SkewnessConfig:
    _target_: str = "tcp.stages.motion.Skewness"


@dataclass
class CrestFactorConfig:
    _target_: str = "tcp.stages.motion.CrestFactor"


@dataclass
class BandPowerConfig:
    _target_: str = "tcp.stages.motion.BandPower"
    f_lo: float = 1.0
    f_hi: float = 30.0
    window: str = "hann"
    min_bins: int = 2


def stage_specs():
    return [
        StageSpec("motion", "amplitude", AmplitudeConfig, "peak-to-peak vertical acceleration (eq. 3.14), g"),
        StageSpec("motion", "rms", RmsConfig, "RMS of the mean-removed vertical acceleration, g"),
        StageSpec(
            "motion", "kurtosis", KurtosisConfig, "kurtosis of the vertical acceleration (Fisher/excess by default), 1"
        ),
        StageSpec("motion", "skewness", SkewnessConfig, "skewness of the vertical acceleration (biased moments), 1"),
        StageSpec("motion", "crest", CrestFactorConfig, "crest factor max|a - mean| / RMS, 1"),
        StageSpec(
            "motion",
            "band_power",
            BandPowerConfig,
            "power of the mean-removed acceleration in 1-30 Hz (periodogram), g^2",
        ),
    ]


def feature_names() -> list[str]:
    """Names of the built-in motion features, in :func:`stage_specs` order."""
    return [s.name for s in stage_specs()]


def build_motion(name: str, **options) -> Motion:
    """Build a built-in motion stage by name, without Hydra (for scripts and readers such as BorealTC's).

    ``options`` override fields of the stage's config dataclass. An unknown name or option raises
    ``ValueError`` listing what exists.
    """
    specs = {s.name: s for s in stage_specs()}
    if name not in specs:
        raise ValueError(f"unknown motion feature {name!r}; allowed: {list(specs)}")
    cfg = specs[name].config
    allowed = [f.name for f in fields(cfg) if f.name != "_target_"]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f"motion feature {name!r} has no option(s) {unknown}; allowed: {allowed}")
    kwargs = {f: getattr(cfg(), f) for f in allowed}
    kwargs.update(options)
    module, _, attr = cfg._target_.rpartition(".")
    return getattr(importlib.import_module(module), attr)(**kwargs)
