"""BorealTC-style CSV runs: reading, validation, odometry, distance segments, motion_stats, the command."""

import functools
import os
from pathlib import Path

import numpy as np
import pytest

from tcp import G
from tcp.data.borealtc.command import main
from tcp.data.borealtc.runs import find_runs, odometry_distance, read_run
from tcp.data.borealtc.segments import (
    SKIP_IMU_GAP,
    SKIP_INCOMPLETE,
    SKIP_NOT_MOVING,
    SKIP_ODOM_GAP,
    segment_by_distance,
)
from tcp.data.borealtc.stats import (
    check_speed_bins,
    motion_stats,
    speed_bin_index,
    speed_bin_outside,
    speed_bin_rows,
)
from tcp.core.errors import InputError

FS = 100.0
AMP_G = 0.1  # vertical vibration amplitude of the synthetic runs, g


def _write(path, header, cols, fmt="%.9g"):
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [",".join(header)]
    for row in zip(*cols):
        lines.append(",".join(("nan" if isinstance(v, float) and np.isnan(v) else fmt % v) for v in row))
    path.write_text("\n".join(lines) + "\n")
    return path


def imu_stream(duration, fs=FS, amp=AMP_G):
    t = np.round(np.arange(0.0, duration + 1e-9, 1.0 / fs), 6)
    az = G * (1.0 + amp * np.cos(2 * np.pi * 10.0 * t))  # its peaks and troughs are sampled
    return t, az


def write_run(root, cls="GRAVEL", nn="00", duration=20.3, speed=0.25, imu=None, pro=None, pro_rate=6.5):
    """A run at constant ``speed`` (or a callable of time) with a 10 Hz vibration of AMP_G g."""
    t, az = imu if imu is not None else imu_stream(duration)
    if pro is None:
        tp = np.arange(0.0, duration + 1.0 / pro_rate, 1.0 / pro_rate)  # covers the IMU's span
        v = speed(tp) if callable(speed) else np.full(tp.size, float(speed))
        pro = (tp, v, v)
    tp, vl, vr = pro
    n = len(tp)
    w = np.zeros(len(t))
    ip = _write(root / cls / f"imu_{nn}.csv", ["time", "wx", "wy", "wz", "ax", "ay", "az"], [t, w, w, w, w, w, az])
    pp = _write(
        root / cls / f"pro_{nn}.csv", ["time", "curL", "curR", "velL", "velR"], [tp, np.ones(n), np.ones(n), vl, vr]
    )
    return ip, pp


def segments_of(ip, pp, **kw):
    seg_kw = {k: kw.pop(k) for k in ("length", "min_speed") if k in kw}
    run = read_run(ip, pp, **kw)
    speed, dist = run.odometry()
    return run, segment_by_distance(run.imu_t, dist, speed, imu_gaps=run.imu_gaps, odom_gaps=run.odom_gaps, **seg_kw)


# -- kernels -------------------------------------------------------------------------------------


def test_odometry_distance_constant_and_backward_speed():
    ti = np.arange(0.0, 10.0, 0.01)
    tp = np.arange(0.0, 10.5, 0.15)
    for v in (0.3, -0.3):
        speed, s = odometry_distance(ti, tp, np.full(tp.size, v), np.full(tp.size, v))
        np.testing.assert_allclose(speed, 0.3)
        np.testing.assert_allclose(s, 0.3 * ti, atol=1e-12)
    # a pivot turn (left forward, right backward) is no travel
    speed, s = odometry_distance(ti, tp, np.full(tp.size, 0.4), np.full(tp.size, -0.4))
    assert np.all(speed == 0) and np.all(s == 0)


def test_odometry_is_not_extrapolated():
    ti = np.arange(0.0, 10.0, 0.01)
    tp = np.arange(1.0, 9.0, 0.15)
    speed, s = odometry_distance(ti, tp, np.full(tp.size, 0.2), np.full(tp.size, 0.2))
    inside = (ti >= tp[0]) & (ti <= tp[-1])
    assert np.all(np.isnan(s[~inside])) and np.all(np.isfinite(s[inside]))
    assert s[inside][0] == 0.0
    assert np.nanmax(s) == pytest.approx(0.2 * (ti[inside][-1] - ti[inside][0]))


def test_segment_by_distance_hand_made():
    t = np.arange(0.0, 2.05, 0.1)  # 21 samples
    s = 0.5 * t  # 0.5 m/s: 1.0 m at t = 2.0
    seg = segment_by_distance(t, s, np.full(t.size, 0.5), length=0.3)
    # edges 0, 0.3, 0.6, 0.9: samples [0, 6), [6, 12), [12, 18), then 0.9-1.0 m incomplete
    assert seg.start.tolist() == [0, 6, 12, 18] and seg.stop.tolist() == [6, 12, 18, 21]
    assert seg.reason.tolist() == ["", "", "", SKIP_INCOMPLETE]
    np.testing.assert_allclose(seg.mean_speed, 0.5)
    with pytest.raises(ValueError, match="segment_length must be a positive distance"):
        segment_by_distance(t, s, s, length=0.0)


# -- reading and segmenting synthetic runs --------------------------------------------------------


def test_known_speed_gives_known_segments(tmp_path):
    ip, pp = write_run(tmp_path, duration=20.3, speed=0.25)  # 5.075 m: 20 full segments of 0.25 m
    run, seg = segments_of(ip, pp)
    assert run.imu_rate == pytest.approx(100.0)
    assert np.nanmax(run.odometry()[1]) == pytest.approx(0.25 * 20.3, rel=1e-6)
    assert int(seg.ok.sum()) == 20
    assert seg.dropped == {SKIP_INCOMPLETE: 1}
    # each 0.25 m at 0.25 m/s is 1 s, i.e. 100 IMU samples
    assert set((seg.stop - seg.start)[seg.ok].tolist()) <= {99, 100, 101}
    np.testing.assert_allclose(seg.mean_speed[seg.ok], 0.25)
    assert run.az.mean() == pytest.approx(1.0, abs=1e-3)  # converted to g


def test_backward_run_gives_the_same_segments(tmp_path):
    fwd = segments_of(*write_run(tmp_path / "f", speed=0.25))[1]
    bwd = segments_of(*write_run(tmp_path / "b", speed=-0.25))[1]
    np.testing.assert_array_equal(fwd.start, bwd.start)
    np.testing.assert_array_equal(fwd.stop, bwd.stop)
    np.testing.assert_array_equal(fwd.reason, bwd.reason)
    np.testing.assert_allclose(fwd.mean_speed, bwd.mean_speed)


def test_standing_still_is_dropped_and_counted(tmp_path):
    # drive 10.1 s, stand 20 s, drive 10 s at 0.25 m/s: the segment holding the stop is not moving
    speed = lambda t: np.where((t > 10.1) & (t < 30.1), 0.0, 0.25)  # noqa: E731
    run, seg = segments_of(*write_run(tmp_path, duration=40.1, speed=speed, pro_rate=10.0))
    assert seg.dropped[SKIP_NOT_MOVING] == 1
    assert int(seg.ok.sum()) == 19
    k = np.flatnonzero(seg.reason == SKIP_NOT_MOVING)[0]
    assert run.imu_t[seg.start[k]] < 10.1 and run.imu_t[seg.stop[k] - 1] > 30.1
    assert np.all(seg.mean_speed[seg.ok] >= 0.05)


@pytest.mark.parametrize("speed, kept", [(0.04, 0), (0.06, 4)])
def test_min_speed_threshold(tmp_path, speed, kept):
    _, seg = segments_of(*write_run(tmp_path, duration=20.0, speed=speed))  # 0.8 m / 1.2 m
    assert int(seg.ok.sum()) == kept
    if not kept:  # 3 full segments and the incomplete last one, which reports the more telling reason
        assert seg.dropped == {SKIP_NOT_MOVING: 4}


def test_imu_gap_drops_its_segments(tmp_path):
    t, az = imu_stream(20.3)
    keep = ~((t > 5.52) & (t < 5.8)) & ~((t > 5.9) & (t < 6.1))  # 1.38-1.45 m; 1.475-1.525 m (an edge)
    ip, pp = write_run(tmp_path, imu=(t[keep], az[keep]))
    run, seg = segments_of(ip, pp)
    assert len(run.imu_gaps) == 2 and run.imu_gaps[0] == (5.52, 5.8)
    assert np.flatnonzero(seg.reason == SKIP_IMU_GAP).tolist() == [5, 6]
    assert int(seg.ok.sum()) == 18
    with pytest.raises(
        InputError,
        match=r"imu_00\.csv: column 'time': gap of 0\.280 s between t=5\.52 s and t=5\.8 s exceeds max_imu_gap=0\.05 s \(2 such gap",
    ):
        read_run(ip, pp, gaps="error")
    # a looser limit accepts them
    assert segments_of(ip, pp, max_imu_gap=0.5)[1].dropped == {SKIP_INCOMPLETE: 1}


def test_odometry_gap_drops_its_segments(tmp_path):
    tp = np.arange(0.0, 20.3 + 1e-9, 1 / 6.5)
    tp = tp[(tp < 8.0) | (tp > 10.0)]
    v = np.full(tp.size, 0.25)
    run, seg = segments_of(*write_run(tmp_path, pro=(tp, v, v)))
    assert len(run.odom_gaps) == 1
    t0, t1 = run.odom_gaps[0]  # about 7.85-10.15 s at 0.25 m/s: 1.96-2.54 m, segments 7 to 10
    assert np.flatnonzero(seg.reason == SKIP_ODOM_GAP).tolist() == list(
        range(int(0.25 * t0 / 0.25), int(0.25 * t1 / 0.25) + 1)
    )
    with pytest.raises(
        InputError,
        match=r"pro_00\.csv: column 'time': gap of 2\.308 s between t=7\.846\d* s and t=10\.15\d* s exceeds max_odom_gap=1\.0 s",
    ):
        read_run(run.imu_path, run.pro_path, gaps="error")


def test_nan_rows_error_or_counted_skip(tmp_path):
    t, az = imu_stream(20.3)
    az[300] = np.nan
    ip, pp = write_run(tmp_path, imu=(t, az))
    with pytest.raises(
        InputError, match=r"imu_00\.csv: row 302, column 'az' \(time 3\.0 s\): non-finite value nan \(1 row"
    ):
        read_run(ip, pp)
    run, seg = segments_of(ip, pp, bad_rows="skip")
    assert run.skipped_rows == {"imu_00.csv: non_finite": 1}
    assert run.imu_gaps == []  # one missing sample is a 0.02 s spacing, under the limit
    assert int(seg.ok.sum()) == 20


def test_nan_wheel_speed_names_pro_file(tmp_path):
    tp = np.arange(0.0, 20.4, 1 / 6.5)
    vl, vr = np.full(tp.size, 0.25), np.full(tp.size, 0.25)
    vr[7] = np.inf
    ip, pp = write_run(tmp_path, pro=(tp, vl, vr))
    with pytest.raises(
        InputError, match=r"pro_00\.csv: row 9, column 'velR' \(time 1\.07\d* s\): non-finite value inf"
    ):
        read_run(ip, pp)


def test_duplicate_timestamps_error_or_counted_skip(tmp_path):
    t, az = imu_stream(20.3)
    t, az = np.insert(t, 501, t[500]), np.insert(az, 501, az[500])
    ip, pp = write_run(tmp_path, imu=(t, az))
    with pytest.raises(
        InputError, match=r"imu_00\.csv: row 503, column 'time': duplicate time 5\.0 s, same as row 502"
    ):
        read_run(ip, pp)
    run, seg = segments_of(ip, pp, bad_rows="skip")
    assert run.skipped_rows == {"imu_00.csv: duplicate_time": 1}
    assert run.imu_t.size == t.size - 1 and np.all(np.diff(run.imu_t) > 0)
    assert int(seg.ok.sum()) == 20


def test_unsorted_timestamps_always_error(tmp_path):
    t, az = imu_stream(20.3)
    t[[700, 701]] = t[[701, 700]]
    ip, pp = write_run(tmp_path, imu=(t, az))
    for bad_rows in ("error", "skip"):
        with pytest.raises(
            InputError, match=r"imu_00\.csv: row 703, column 'time': time 7\.0 s is before the previous row's 7\.01 s"
        ):
            read_run(ip, pp, bad_rows=bad_rows)


def test_missing_column_file_and_folder(tmp_path):
    ip, pp = write_run(tmp_path)
    pp.write_text("time,curL,curR,velL\n0,1,1,0.2\n")
    with pytest.raises(InputError, match=r"pro_00\.csv: missing column\(s\) \['velR'\]"):
        read_run(ip, pp)
    pp.unlink()
    with pytest.raises(InputError, match=r"pro_00\.csv: missing: the wheel-speed file of run 00"):
        find_runs(tmp_path)
    with pytest.raises(InputError, match="BorealTC data folder not found"):
        find_runs(tmp_path / "nope")
    (tmp_path / "EMPTY").mkdir()
    with pytest.raises(InputError, match="no runs found"):
        find_runs(tmp_path / "EMPTY")
    with pytest.raises(ValueError, match=r"bad_rows must be one of \['error', 'skip'\]"):
        read_run(ip, pp, bad_rows="ignore")


def test_imu_outside_odometry_is_counted_not_extrapolated(tmp_path):
    tp = np.arange(0.0, 15.0, 1 / 6.5)  # odometry ends ~5 s before the IMU
    v = np.full(tp.size, 0.25)
    ip, pp = write_run(tmp_path, pro=(tp, v, v))
    st = motion_stats(tmp_path, features=("amplitude",))
    r = st.runs[0]
    assert r.imu_outside_odometry == int((imu_stream(20.3)[0] > tp[-1]).sum())
    assert r.distance_m == pytest.approx(0.25 * tp[-1], abs=0.01)
    assert r.n_segments == int(0.25 * tp[-1] / 0.25)


# -- motion_stats and the command -----------------------------------------------------------------


@pytest.fixture
def two_classes(tmp_path):
    write_run(tmp_path, "GRAVEL", "00", speed=0.25)
    write_run(tmp_path, "GRAVEL", "02", duration=10.3, speed=-0.5)
    write_run(tmp_path, "TILES", "00", imu=imu_stream(20.3, amp=0.05), speed=0.25)
    return tmp_path


def test_motion_stats_per_run_and_class(two_classes):
    st = motion_stats(two_classes)
    assert [(r.terrain, r.run, r.n_segments) for r in st.runs] == [
        ("GRAVEL", "00", 20),
        ("GRAVEL", "02", 20),
        ("TILES", "00", 20),
    ]
    g, t = st.classes["GRAVEL"], st.classes["TILES"]
    assert g.n_segments == 40 and g.counts["amplitude"] == 40 and g.dropped == {SKIP_INCOMPLETE: 2}
    assert g.medians["amplitude"] == pytest.approx(2 * AMP_G, rel=2e-2)
    assert t.medians["amplitude"] == pytest.approx(0.1, rel=2e-2)
    assert g.medians["rms"] == pytest.approx(AMP_G / np.sqrt(2), rel=2e-2)
    assert g.medians["crest"] == pytest.approx(np.sqrt(2), rel=3e-2)
    assert g.medians["kurtosis"] == pytest.approx(-1.5, abs=3e-2)
    assert g.medians["band_power"] == pytest.approx(AMP_G**2 / 2, rel=2e-2)
    # the class median pools the segments of its runs
    pooled = np.concatenate([r.values["rms"] for r in g.runs])
    assert g.medians["rms"] == np.median(pooled)


def test_segment_speed_is_distance_over_time(tmp_path):
    """A run that drives 0.2 m/s for 10 s, then 0.4 m/s: each segment's speed is its distance over its time
    (0.2 or 0.4 where it lies in one stretch, between the two for the segment across the change)."""
    speed = lambda t: np.where(t < 10.0, 0.2, 0.4)  # noqa: E731
    _, seg = segments_of(*write_run(tmp_path, duration=20.3, speed=speed, pro_rate=10.0))
    ok = seg.ok
    assert seg.speed.shape == seg.mean_speed.shape
    np.testing.assert_allclose(seg.speed[ok][:6], 0.2, rtol=1e-9)
    np.testing.assert_allclose(seg.speed[ok][-10:], 0.4, rtol=1e-9)
    assert np.all((seg.speed[ok] >= 0.2 - 1e-9) & (seg.speed[ok] <= 0.4 + 1e-9))
    assert np.ptp(seg.speed[ok]) == pytest.approx(0.2)
    across = (seg.speed[ok] > 0.2 + 1e-6) & (seg.speed[ok] < 0.4 - 1e-6)
    # only the segments that hold the change (the wheel speed is interpolated linearly over 9.9-10.0 s, across
    # the 2 m segment edge), consecutive
    k = np.flatnonzero(across)
    assert 1 <= k.size <= 2 and np.all(np.diff(k) == 1)


def test_speed_bins_known_answers():
    e = (0.05, 0.15, 0.25, 1.0)
    np.testing.assert_array_equal(
        speed_bin_index([0.0, 0.05, 0.1, 0.15, 0.3, 1.0, 1.2, np.nan], e), [-1, 0, 0, 1, 2, 2, -1, -1]
    )
    assert check_speed_bins(["0.1", 1]) == (0.1, 1.0)
    for bad in ([0.1], [0.2, 0.1], [0.1, 0.1], [-0.1, 0.2], [0.1, float("inf")], ["fast", 1]):
        with pytest.raises(ValueError, match=r"^speed_bins="):
            check_speed_bins(bad)


def test_motion_stats_per_speed_bin(tmp_path):
    """Two runs on one class, at 0.1 and 0.3 m/s with vibration amplitudes 0.05 and 0.15 g, and one at 1.5 m/s
    (outside the default bins): each bin holds its run's segments and medians, the fast one is counted apart."""
    write_run(tmp_path, "GRAVEL", "00", imu=imu_stream(20.3, amp=0.05), speed=0.1)  # 2.03 m: 8 segments
    write_run(tmp_path, "GRAVEL", "02", imu=imu_stream(20.3, amp=0.15), speed=0.3)  # 6.09 m: 24 segments
    write_run(tmp_path, "GRAVEL", "03", imu=imu_stream(2.1, amp=0.15), speed=1.5)  # 3.15 m: 12 segments
    st = motion_stats(tmp_path, features=("amplitude",))
    rows = speed_bin_rows(st)
    assert [(r["lo"], r["hi"], r["n"]) for r in rows] == [(0.05, 0.15, 8), (0.25, 0.35, 24)]
    assert rows[0]["median_speed"] == pytest.approx(0.1) and rows[1]["median_speed"] == pytest.approx(0.3)
    assert rows[0]["medians"]["amplitude"] == pytest.approx(0.1, rel=2e-2)
    assert rows[1]["medians"]["amplitude"] == pytest.approx(0.3, rel=2e-2)
    assert speed_bin_outside(st) == 12 == st.classes["GRAVEL"].n_segments - 32
    out = st.format()
    assert "Per class and speed bin" in out and "12 segment(s) outside the bins" in out
    line = [ln for ln in out.split("Per class and speed bin")[1].splitlines() if ln.startswith("GRAVEL ")][1]
    assert line.split()[1:4] == ["0.25-0.35", "24", "0.300"]
    wide = motion_stats(tmp_path, features=("amplitude",), speed_bins=(0.0, 0.2, 2.0))
    assert [(r["lo"], r["n"]) for r in speed_bin_rows(wide)] == [(0.0, 8), (0.2, 36)] and speed_bin_outside(wide) == 0


def test_motion_stats_rejects_unknown_feature(two_classes):
    with pytest.raises(ValueError, match=r"unknown motion feature 'peak'; allowed"):
        motion_stats(two_classes, features=("peak",))


def test_command_prints_tables(two_classes, capsys, monkeypatch):
    assert main([str(two_classes), "--features", "amplitude,rms"]) == 0
    out = capsys.readouterr().out
    assert "Per class: medians" in out and "amplitude [g]" in out and "band_power" not in out
    line = [ln for ln in out.split("Per class")[1].splitlines() if ln.startswith("TILES ")][0]
    assert line.split()[1:4] == ["1", "20", "1"]  # runs, segments, dropped
    assert "GRAVEL/00: segments: run_ends_within_segment 1" in out
    monkeypatch.setenv("TCP_BOREALTC_DIR", str(two_classes))
    assert main(["--features", "rms"]) == 0
    assert main([str(two_classes / "missing")]) == 2
    assert "BorealTC data folder not found" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(two_classes), "--features", "peak"])
    assert main([str(two_classes), "--features", "rms", "--speed-bins", "0,0.3,0.6"]) == 0
    out = capsys.readouterr().out.split("Per class and speed bin")[1]
    assert [ln.split()[:3] for ln in out.splitlines() if ln.startswith(("GRAVEL ", "TILES "))] == [
        ["GRAVEL", "0-0.3", "20"],
        ["GRAVEL", "0.3-0.6", "20"],
        ["TILES", "0-0.3", "20"],
    ]
    with pytest.raises(SystemExit):
        main([str(two_classes), "--speed-bins", "0.3,0.1"])
    assert "--speed-bins '0.3,0.1'" in capsys.readouterr().err
    monkeypatch.delenv("TCP_BOREALTC_DIR")
    with pytest.raises(SystemExit):
        main([])


# -- the real BorealTC excerpt (../shared/data/borealtc, through TCP_BOREALTC_DIR) ----------------


def real_root() -> Path:
    """$TCP_BOREALTC_DIR: unset skips, but fails under CI (``CI`` set to ``true`` or ``1``); set to a missing
    folder fails. CI must not pass without its data."""
    d = os.environ.get("TCP_BOREALTC_DIR")
    if not d:
        why = "TCP_BOREALTC_DIR is not set (.ci/run sets it to ../shared/data/borealtc)"
        if os.environ.get("CI", "").strip().lower() in ("true", "1", "yes"):
            pytest.fail(f"CI={os.environ['CI']}: {why}; CI must not pass without the real BorealTC data")
        pytest.skip(why)
    root = Path(d)
    if not root.is_dir():
        pytest.fail(f"TCP_BOREALTC_DIR={d} is set but is not a folder: the real BorealTC data is missing")
    return root


@functools.lru_cache(maxsize=1)
def _real_stats(root):
    return motion_stats(root)


def test_real_root_policy(monkeypatch, tmp_path):
    monkeypatch.delenv("TCP_BOREALTC_DIR", raising=False)
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception):
        real_root()
    monkeypatch.setenv("TCP_BOREALTC_DIR", str(tmp_path / "missing"))
    with pytest.raises(pytest.fail.Exception, match="is set but is not a folder"):
        real_root()


@pytest.mark.parametrize("ci", ["true", "1"])
def test_real_root_fails_under_ci_without_its_data(monkeypatch, ci):
    """Under CI (``CI=true``, as CI services set it) an unset TCP_BOREALTC_DIR fails: CI must not pass without the data."""
    monkeypatch.delenv("TCP_BOREALTC_DIR", raising=False)
    monkeypatch.setenv("CI", ci)
    with pytest.raises((pytest.fail.Exception, pytest.skip.Exception)) as outcome:
        real_root()
    assert outcome.type is pytest.fail.Exception, f"skipped under CI={ci}: {outcome.value}"
    assert "TCP_BOREALTC_DIR is not set" in str(outcome.value) and "CI" in str(outcome.value)
    monkeypatch.setenv("CI", "false")
    with pytest.raises(pytest.skip.Exception):
        real_root()


def test_real_every_class_has_segments_and_plausible_amplitude():
    st = _real_stats(real_root())
    assert set(st.classes) == {"ASPHALT", "FLOORING", "ICE", "SANDY_LOAM", "SNOW"}
    for name, c in st.classes.items():
        assert c.n_segments >= 20, name
        assert 0.05 <= c.medians["amplitude"] <= 2.0, (name, c.medians["amplitude"])
        # band power (1-30 Hz) is part of the variance: below RMS^2 (the rest lies under 1 Hz or above 30 Hz)
        assert c.medians["band_power"] < c.medians["rms"] ** 2, name
        assert np.all(c.values["crest"] >= 1.0), name
    # snow rides rougher than ice
    assert st.classes["SNOW"].medians["amplitude"] > 2 * st.classes["ICE"].medians["amplitude"]


def test_real_distance_and_segments_are_consistent():
    st = _real_stats(real_root())
    for r, (terrain, nn, imu, pro) in zip(st.runs, find_runs(real_root())):
        run = read_run(imu, pro, terrain, nn)
        # the trapezoid of |v| on the wheel-speed clock, clipped to the IMU's span
        inside = (run.pro_t >= run.imu_t[0]) & (run.pro_t <= run.imu_t[-1])
        v = np.abs(0.5 * (run.vel_l + run.vel_r))[inside]
        tp = run.pro_t[inside]
        ref = float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(tp)))
        assert r.distance_m == pytest.approx(ref, rel=0.03, abs=0.05), (terrain, nn)
        assert r.n_segments + sum(r.dropped.values()) <= r.distance_m / 0.25 + 1
        assert np.all(r.mean_speed >= 0.05)
        if np.all(run.vel_l == 0) and np.all(run.vel_r == 0):  # a run that never moves yields nothing
            assert r.n_segments == 0 and r.dropped == {SKIP_NOT_MOVING: 1}, (terrain, nn)


def test_real_vibration_rises_with_speed_in_every_class():
    """The real runs' speed bins: every kept segment is in a bin (the default edges cover the Husky's speeds),
    each bin's median speed lies in it, and where a class has two bins of 20 segments or more the faster one
    rides rougher (RMS and peak-to-peak)."""
    st = _real_stats(real_root())
    rows = speed_bin_rows(st)
    assert speed_bin_outside(st) == 0
    for name, c in st.classes.items():
        mine = [r for r in rows if r["terrain"] == name]
        assert sum(r["n"] for r in mine) == c.n_segments, name
        assert all(r["lo"] <= r["median_speed"] <= r["hi"] for r in mine), name
        big = [r for r in mine if r["n"] >= 20]
        for slow, fast in zip(big, big[1:]):
            for f in ("rms", "amplitude"):
                assert fast["medians"][f] > slow["medians"][f], (name, f, slow, fast)
    assert sum(len([r for r in rows if r["terrain"] == n and r["n"] >= 20]) >= 2 for n in st.classes) >= 3


def test_real_accelerometer_at_rest_reads_one_g():
    az_rest, quiet = [], []
    for terrain, nn, imu, pro in find_runs(real_root()):
        run = read_run(imu, pro, terrain, nn)
        still = np.interp(run.imu_t, run.pro_t, np.abs(run.vel_l) + np.abs(run.vel_r), left=np.nan, right=np.nan) == 0
        if still.sum() >= 100:
            az_rest.append(run.az[still])
            quiet.append(run.az[still].std())
    assert len(az_rest) >= 3, "expected rest periods (both wheels stopped) in several runs"
    assert np.concatenate(az_rest).mean() == pytest.approx(1.0, abs=0.03)
    assert min(quiet) < 0.03  # a resting IMU is quiet (thesis Table 4.2: std about 0.01 g)
