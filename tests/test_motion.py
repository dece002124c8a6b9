"""Motion features (SPEC §6): known answers, scipy.stats oracles, invariants and errors."""

import numpy as np
import pytest
from omegaconf import OmegaConf
from scipy import stats

from tcp.core import plugins
from tcp.stages.motion import BandPower, Kurtosis, build_motion, feature_names, stage_specs

FS = 100.0


def sine(n, amp=0.3, freq=10.0, offset=1.0, phase=0.3, fs=FS):
    t = np.arange(n) / fs
    return offset + amp * np.sin(2 * np.pi * freq * t + phase)


def test_builtin_features_are_registered():
    assert feature_names() == ["amplitude", "rms", "kurtosis", "skewness", "crest", "band_power"]
    for spec in stage_specs():
        stage = build_motion(spec.name)
        assert isinstance(stage.unit, str) and stage.unit
        # the same config through Hydra's instantiate (the path `motion=<name>` takes)
        built = plugins.instantiate(OmegaConf.structured(spec.config))
        x = np.random.default_rng(1).normal(1.0, 0.1, 120)
        assert built(x, FS) == stage(x, FS)


@pytest.mark.parametrize("n", [100, 137])
def test_sine_known_answers(n):
    a = 0.3
    x = sine(n, amp=a, phase=np.pi / 2)  # a cosine: its peak and trough are sampled
    assert build_motion("amplitude")(x, FS) == pytest.approx(2 * a, rel=1e-12)
    # RMS and crest of a sine: A/sqrt(2) and sqrt(2); exact over whole periods (n = 100 is 10 periods)
    tol = 1e-9 if n == 100 else 2e-2
    assert build_motion("rms")(x, FS) == pytest.approx(a / np.sqrt(2), rel=tol)
    assert build_motion("crest")(x, FS) == pytest.approx(np.sqrt(2), rel=tol if n == 100 else 3e-2)
    assert build_motion("kurtosis")(x, FS) == pytest.approx(-1.5, abs=1e-9 if n == 100 else 2e-2)
    assert build_motion("skewness")(x, FS) == pytest.approx(0.0, abs=1e-9 if n == 100 else 5e-2)
    # band power 1-30 Hz of a 10 Hz sine of amplitude A: A^2 / 2 (Hann window keeps leakage in band)
    assert build_motion("band_power")(x, FS) == pytest.approx(a**2 / 2, rel=1e-2)


def test_band_power_excludes_out_of_band_sine():
    x = sine(200, amp=0.3, freq=40.0) + sine(200, amp=0.1, freq=5.0, offset=0.0)
    assert build_motion("band_power")(x, FS) == pytest.approx(0.1**2 / 2, rel=2e-2)


def test_band_power_full_band_boxcar_is_parseval():
    x = np.random.default_rng(0).normal(1.0, 0.2, 128)
    full = BandPower(f_lo=0.0, f_hi=FS / 2, window="boxcar")
    assert full(x, FS) == pytest.approx(np.var(x), rel=1e-12)


def test_band_power_white_noise_fraction_of_variance():
    x = np.random.default_rng(2).normal(0.0, 0.1, 200_000)
    # white noise spreads its variance evenly over 0-50 Hz: 29/50 of it lies in 1-30 Hz
    assert build_motion("band_power")(x, FS) == pytest.approx(0.01 * 29 / 50, rel=2e-2)


@pytest.mark.parametrize("fisher", [True, False])
def test_kurtosis_matches_scipy(fisher):
    x = np.random.default_rng(3).standard_t(5, 300)
    assert Kurtosis(fisher=fisher)(x, FS) == pytest.approx(stats.kurtosis(x, fisher=fisher), rel=1e-12)
    assert build_motion("kurtosis", fisher=fisher)(x, FS) == pytest.approx(stats.kurtosis(x, fisher=fisher), rel=1e-12)


def test_skewness_matches_scipy():
    x = np.random.default_rng(4).exponential(0.2, 300)
    assert build_motion("skewness")(x, FS) == pytest.approx(stats.skew(x), rel=1e-12)
    assert build_motion("skewness")(x, FS) > 1.0  # exponential: skewness 2


def test_crest_factor_closed_forms():
    square = np.tile([1.2, 0.8], 50)
    assert build_motion("crest")(square, FS) == pytest.approx(1.0)
    spike = np.zeros(100)
    spike[10] = 1.0
    # one spike of 1 in n samples: max |d| = 1 - 1/n, rms = sqrt((n - 1)) / n
    n = 100
    assert build_motion("crest")(spike, FS) == pytest.approx((1 - 1 / n) / (np.sqrt(n - 1) / n))


def test_invariants_offset_and_scale():
    x = np.random.default_rng(5).normal(1.0, 0.1, 150)
    for name in feature_names():
        f = build_motion(name)
        assert f(x + 0.5, FS) == pytest.approx(f(x, FS), rel=1e-9, abs=1e-12), name  # gravity/bias does not count
    assert build_motion("amplitude")(3 * x, FS) == pytest.approx(3 * build_motion("amplitude")(x, FS))
    assert build_motion("rms")(3 * x, FS) == pytest.approx(3 * build_motion("rms")(x, FS))
    assert build_motion("band_power")(3 * x, FS) == pytest.approx(9 * build_motion("band_power")(x, FS))
    for name in ("kurtosis", "skewness", "crest"):
        assert build_motion(name)(3 * x, FS) == pytest.approx(build_motion(name)(x, FS)), name


@pytest.mark.parametrize("name", feature_names())
@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros(0), "non-empty 1-D"),
        (np.ones((4, 25)), "non-empty 1-D"),
        (np.r_[sine(50), np.nan], "1 non-finite"),
        (np.r_[sine(50), np.inf, -np.inf], "2 non-finite"),
    ],
)
def test_bad_segments_raise(name, bad, match):
    with pytest.raises(ValueError, match=match):
        build_motion(name)(bad, FS)


@pytest.mark.parametrize("name", ["kurtosis", "skewness", "crest"])
def test_constant_segment_has_no_shape(name):
    with pytest.raises(ValueError, match=f"{name}.* undefined for a constant segment"):
        build_motion(name)(np.full(50, 1.03), FS)
    assert build_motion("rms")(np.full(50, 1.03), FS) == pytest.approx(0.0, abs=1e-15)


def test_band_power_too_short_and_nyquist():
    with pytest.raises(
        ValueError, match=r"segment of 4 samples at 100 Hz is too short for band_power \[1, 30\] Hz: 1 periodogram bin"
    ):
        build_motion("band_power")(np.array([1.0, 1.1, 0.9, 1.0]), FS)
    assert np.isfinite(build_motion("band_power")(sine(8), FS))  # 8 samples: bins 12.5 and 25 Hz in band
    with pytest.raises(ValueError, match=r"exceeds the Nyquist frequency 20 Hz of fs=40 Hz"):
        build_motion("band_power")(sine(100, fs=40.0), 40.0)
    with pytest.raises(ValueError, match="positive sampling rate"):
        build_motion("band_power")(sine(100), 0.0)


def test_bad_options_list_what_exists():
    with pytest.raises(ValueError, match=r"unknown motion feature 'peak'; allowed: \['amplitude', 'rms', 'kurtosis'"):
        build_motion("peak")
    with pytest.raises(
        ValueError,
        match=r"motion feature 'band_power' has no option\(s\) \['fmax'\]; allowed: \['f_lo', 'f_hi', 'window', 'min_bins'\]",
    ):
        build_motion("band_power", fmax=20)
    with pytest.raises(ValueError, match="0 <= f_lo < f_hi"):
        BandPower(f_lo=30.0, f_hi=1.0)
    with pytest.raises(ValueError, match="is not a scipy.signal window"):
        BandPower(window="nosuchwindow")


def test_deterministic():
    x = np.random.default_rng(6).normal(1.0, 0.1, 90)
    for name in feature_names():
        assert build_motion(name)(x, FS) == build_motion(name)(x.copy(), FS)
