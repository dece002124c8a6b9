"""Streaming pairing (tcp.online.pairing, issue 32): recorded and simulated runs replayed through
StreamPairer give the offline pairing's labels bit for bit, whatever the interleaving of the streams; frames
never driven over expire and are counted; the buffers stay bounded; bad stamps are refused by stream."""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np
import pytest

from tcp.core.errors import ConfigError, InputError
from tcp.core.io import read_csv
from tcp.data.pairing import SKIP_IMU_GAP, SKIP_NOT_COVERED, SKIP_NOT_MOVING, SKIP_NOT_REACHED, pair_frames
from tcp.data.runlog import integrate_wheel_odometry, path_distance, read_runlog
from tcp.online.pairing import SKIP_EXPIRED, SKIP_LATE, PoseDistance, StreamPairer, WheelDistance
from tcp.robot.camera import thesis_calibration
from tcp.robot.geometry import RobotGeometry
from tcp.stages.motion import build_motion
from tcp.stages.roi import WheelTrackRoi

ROBOT = RobotGeometry()
Z_NEAR, Z_FAR = WheelTrackRoi(margin=0.02, length=0.25).ground_interval(thesis_calibration())


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A simulated run log of 8 frames, read back."""
    from tcp.sim import sim_small_config, simulate_run

    root = simulate_run(dataclasses.replace(sim_small_config(), frames_per_run=8), 0, tmp_path_factory.mktemp("sp"))
    return read_runlog(root)


@pytest.fixture(scope="module")
def driven():
    """A longer simulated drive with a varying speed, without images: frames at rest, along the drive, past
    the odometry's reach and after it; IMU gaps of 0.12 s (two at windows' edges); the IMU ending 1.5 s before the odometry."""
    from tcp.sim import sim_speed_config
    from tcp.sim.simulate import drive_run

    d = drive_run(dataclasses.replace(sim_speed_config(), frames_per_run=40), 1, ROBOT)
    _, _, _, odom_s = integrate_wheel_odometry(d.t_odo, d.wheel_l, d.wheel_r, ROBOT)
    end = d.t_odo[-1]
    frame_t = np.concatenate([[-0.1, 0.5, 1.0], d.t_frames, [end - 4.0, end - 0.5, end + 1.0]])
    # gaps inside windows, one just after a window's last sample and one just before a window's first
    pr = pair_frames(frame_t, d.t_imu, d.t_odo, odom_s, Z_NEAR, Z_FAR, ROBOT.wheelbase)
    after, before = d.t_imu[pr.stop[30] - 1], d.t_imu[pr.start[34]]
    gaps = [(t0, t0 + 0.12) for t0 in (20.0, 21.1, 22.3, 23.6)] + [(after + 0.005, after + 0.115)]
    gaps.append((before - 0.115, before - 0.005))  # the samples between the window and the one before it
    keep = ~np.any([(d.t_imu > a) & (d.t_imu < b) for a, b in gaps], axis=0) & (d.t_imu < end - 1.5)
    return {"frame_t": frame_t, "imu_t": d.t_imu[keep], "imu_az": d.az[keep], "odom_t": d.t_odo, "odom_s": odom_s}


def offline(log, motion, fs, **pairing):
    """The offline pairing and labels, as tcp.data.perframe.process_run forms them (image stages aside)."""
    pr = pair_frames(
        log["frame_t"], log["imu_t"], log["odom_t"], log["odom_s"], Z_NEAR, Z_FAR, ROBOT.wheelbase, **pairing
    )
    rows = {}
    for i in np.flatnonzero(pr.ok):
        a, b = pr.start[i], pr.stop[i]
        y = motion(log["imu_az"][a:b], fs)
        rows[int(i)] = (y, pr.speed[i], log["frame_t"][i], pr.frame_s[i], log["imu_t"][a], log["imu_t"][b - 1])
    return pr, rows


def events(log, frame_delay=0.0, imu_burst=None):
    """The three streams merged by delivery time: odometry at its stamp, frames ``frame_delay`` late (their
    features being computed), the IMU at its stamp or, with ``imu_burst`` seconds, in bursts delivered at the
    end of each burst period plus 0.3 s. Each stream stays in stamp order."""
    ev = [(t, 0, "odometry", t, v) for t, v in zip(log["odom_t"], log["odom_s"])]
    for t, az in zip(log["imu_t"], log["imu_az"]):
        deliver = t if imu_burst is None else (np.floor(t / imu_burst) + 1) * imu_burst + 0.3
        ev.append((deliver, 1, "imu", t, az))
    ev += [(t + frame_delay, 2, "frame", t, i) for i, t in enumerate(log["frame_t"])]
    ev.sort(key=lambda e: (e[0], e[1]))
    return [e[2:] for e in ev]


def replay(pairer, evs):
    """Feed the events; returns {frame index: (Labelled, index of the event that released it)}."""
    out = {}
    for k, (kind, t, v) in enumerate(evs):
        if kind == "frame":
            got = pairer.add_frame(t, v, payload=("features", v))
        else:
            got = pairer.add_odometry(t, v) if kind == "odometry" else pairer.add_imu(t, v)
        out.update({lab.frame_id: (lab, k) for lab in got})
    out.update({lab.frame_id: (lab, len(evs)) for lab in pairer.finish()})
    return out


def as_row(lab):
    return (lab.y, lab.speed, lab.t, lab.s, lab.t_window_start, lab.t_window_end)


def imu_rate(log):
    return float(1.0 / np.median(np.diff(log["imu_t"])))


def log_of(run):
    return {
        "frame_t": run.frame_t,
        "imu_t": run.imu_t,
        "imu_az": run.imu_az,
        "odom_t": run.odom_t,
        "odom_s": run.odom_s,
    }


# -- the same labels as offline ----------------------------------------------------------------------
@pytest.mark.parametrize("order", ["merged", "frames_late", "imu_bursts_late"])
def test_a_recorded_run_replayed_gives_the_offline_labels_exactly(logged, order):
    log = log_of(logged)
    fs = logged.imu_rate
    motion = build_motion("amplitude")
    pr, rows = offline(log, motion, fs)
    delays = {"merged": {}, "frames_late": {"frame_delay": 0.4}, "imu_bursts_late": {"imu_burst": 0.7}}[order]
    skips = []
    pairer = StreamPairer(Z_NEAR, Z_FAR, ROBOT.wheelbase, motion, fs, on_skip=lambda *a: skips.append(a))
    got = replay(pairer, events(log, **delays))
    assert rows, "the run pairs some frames"
    assert sorted(got) == sorted(rows)
    for i, (lab, _) in got.items():
        assert as_row(lab) == rows[i], i  # bit for bit: the same arithmetic on the same samples
        assert lab.payload == ("features", i)
    assert pairer.skipped == pr.skipped and pairer.skipped[SKIP_EXPIRED] == 0
    assert sorted(f for f, *_ in skips) == np.flatnonzero(~pr.ok).tolist()
    assert pairer.waiting == 0 and pairer.labelled == len(rows)


@pytest.mark.parametrize("feature", ["amplitude", "rms", "kurtosis", "band_power"])
@pytest.mark.parametrize("window", ["wheels", "origin"])
def test_a_varied_drive_gives_every_offline_label_and_reason(driven, feature, window):
    """Every skip reason of the offline pairing occurs here, and each frame gets the same one."""
    motion, fs = build_motion(feature), imu_rate(driven)
    pr, rows = offline(driven, motion, fs, window=window)
    assert {SKIP_NOT_MOVING, SKIP_NOT_REACHED, SKIP_NOT_COVERED, SKIP_IMU_GAP} <= set(pr.skipped)
    for delays in ({}, {"frame_delay": 0.35, "imu_burst": 1.1}):
        reasons: dict = {}
        pairer = StreamPairer(
            Z_NEAR,
            Z_FAR,
            ROBOT.wheelbase,
            motion,
            fs,
            window=window,
            on_skip=lambda f, t, r, seen=reasons: seen.update({f: r}),
        )
        got = replay(pairer, events(driven, **delays))
        assert {i: as_row(lab) for i, (lab, _) in got.items()} == rows
        assert reasons == {int(i): pr.reason[i] for i in np.flatnonzero(~pr.ok)}
        assert pairer.skipped == pr.skipped


def test_a_frame_is_decided_by_the_first_sample_that_completes_it(driven):
    """Merged in stamp order, each frame comes out with the last of: the odometry sample at or after
    t + 0.25 s, the one past its window's far end, the IMU sample after its window."""
    motion, fs = build_motion("amplitude"), imu_rate(driven)
    pr, rows = offline(driven, motion, fs)
    evs = events(driven)
    got = replay(StreamPairer(Z_NEAR, Z_FAR, ROBOT.wheelbase, motion, fs), evs)
    index = {(kind, t): k for k, (kind, t, _) in enumerate(evs) if kind != "frame"}
    odom_t, odom_s, imu_t = driven["odom_t"], driven["odom_s"], driven["imu_t"]
    hi = pr.frame_s + Z_FAR + 0.5 * ROBOT.wheelbase
    checked = 0
    for i, (lab, k) in got.items():
        n = np.searchsorted(imu_t, lab.t_window_end, side="right")  # the IMU sample after the window
        if n == imu_t.size:
            continue
        at_frame = odom_t[np.searchsorted(odom_t, lab.t + 0.25)]
        past = odom_t[np.argmax(odom_s >= hi[i])]
        frame_event = next(j for j, e in enumerate(evs) if e[0] == "frame" and e[2] == i)
        needed = (index[("odometry", at_frame)], index[("odometry", past)], index[("imu", imu_t[n])], frame_event)
        assert k == max(needed), i
        checked += 1
    assert checked >= len(rows) - 2


def test_the_default_motion_stage_gives_the_data_sets_labels(logged):
    """conf/'s default motion stage is the peak-to-peak amplitude, and the stream labels the frames
    process_run (tcp.data.dataset.build_samples' per-run step) keeps with its y, s, speed and window."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from tcp.cli import conf_dir
    from tcp.core import plugins
    from tcp.data.perframe import process_run
    from tcp.experiment import build_stages
    from tcp.stages.motion import AmplitudeDistance

    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_small"])
    stages = build_stages(cfg)
    assert type(stages["motion"]) is AmplitudeDistance
    pairing_cfg = OmegaConf.to_container(cfg.pairing)
    out = process_run(logged, stages, pairing_cfg, workers=1, progress=False)
    pairer = StreamPairer.from_stages(stages, pairing_cfg, logged.calibration, logged.robot, logged.imu_rate)
    got = {int(logged.frame_id[i]): lab for i, (lab, _) in replay(pairer, events(log_of(logged))).items()}
    assert out["frame_id"].size > 0 and set(out["frame_id"].tolist()) <= set(got)
    for j, fid in enumerate(out["frame_id"].tolist()):
        lab = got[fid]
        assert (lab.y, lab.s, lab.speed) == (out["y"][j], out["s"][j], out["speed"][j])
        assert (lab.t, lab.t_window_start, lab.t_window_end) == (
            out["t"][j],
            out["t_window_start"][j],
            out["t_window_end"][j],
        )


def test_distances_accumulated_sample_by_sample_are_the_readers(logged):
    """WheelDistance over a log's wheels.csv is the reader's odom_s; PoseDistance is path_distance, exactly."""
    wheels = read_csv(logged.root / "wheels.csv", {"t": float, "omega_l": float, "omega_r": float})
    acc = WheelDistance(logged.robot.wheel_radius)
    s = [acc.update(t, a, b) for t, a, b in zip(wheels["t"], wheels["omega_l"], wheels["omega_r"])]
    assert np.array_equal(s, logged.odom_s)
    rng = np.random.default_rng(3)
    z, x = np.cumsum(rng.normal(size=5000)), np.cumsum(rng.normal(size=5000))
    pose = PoseDistance()
    assert np.array_equal([pose.update(a, b) for a, b in zip(z, x)], path_distance(z, x))


# -- synthetic streams ------------------------------------------------------------------------------
def drive(pairer, t0, t1, speed, s0=0.0, odom_rate=20.0, imu_rate=100.0, imu=True, frames=(), az=None):
    """Drive at ``speed`` from ``t0`` to ``t1``: odometry, IMU (a sine; ``az(t)`` to change it) and frames at
    the given stamps, merged in stamp order. Returns the labels and the path distance at ``t1``."""
    ev = [(t, 0, s0 + speed * (t - t0)) for t in np.arange(t0, t1, 1.0 / odom_rate)]
    if imu:
        ev += [(t, 1, 1.0 + 0.1 * np.sin(7.0 * t) if az is None else az(t)) for t in np.arange(t0, t1, 1.0 / imu_rate)]
    ev += [(t, 2, k) for k, t in enumerate(frames)]
    out = []
    for t, kind, v in sorted(ev, key=lambda e: (e[0], e[1])):
        if kind == 0:
            out += pairer.add_odometry(t, v)
        else:
            out += pairer.add_imu(t, v) if kind == 1 else pairer.add_frame(t, (t0, v))
    return out, s0 + speed * (t1 - t0)


def pairer(**options):
    return StreamPairer(Z_NEAR, Z_FAR, ROBOT.wheelbase, build_motion("amplitude"), 100.0, **options)


def test_a_frame_whose_rois_are_never_driven_over_expires_after_expire_time():
    p = pairer(expire_time=30.0)
    _, s = drive(p, 0.0, 2.0, 0.2, frames=[1.5])  # taken moving; the robot stops 0.1 m further
    assert p.waiting == 1
    drive(p, 2.0, 31.4, 0.0, s0=s)  # parked: odometry and IMU go on
    assert p.waiting == 1 and p.skipped[SKIP_EXPIRED] == 0
    drive(p, 31.4, 31.6, 0.0, s0=s)
    assert p.waiting == 0 and p.skipped == Counter({SKIP_EXPIRED: 1})
    assert p.finish() == [] and p.skipped[SKIP_NOT_REACHED] == 0


def test_without_expiry_the_stream_end_decides_it_as_offline():
    p = pairer(expire_time=1e6)
    _, s = drive(p, 0.0, 2.0, 0.2, frames=[1.5])
    drive(p, 2.0, 40.0, 0.0, s0=s)
    assert p.finish() == [] and p.skipped == Counter({SKIP_NOT_REACHED: 1})


def test_a_frame_whose_imu_never_comes_expires_after_expire_distance():
    p = pairer(expire_distance=1.0, expire_time=1e6)
    labs, s = drive(p, 0.0, 6.0, 0.2, frames=[1.0])
    assert len(labs) == 1  # with the IMU: labelled once the wheels passed (0.82 m ahead, 4.1 s at 0.2 m/s)
    _, s = drive(p, 6.0, 6.5, 0.2, s0=s, frames=[6.2])  # the IMU stops at 6.5 s
    t_hi = 6.2 + (Z_FAR + 0.5 * ROBOT.wheelbase) / 0.2  # the frame's window ends here
    _, s = drive(p, 6.5, t_hi + 4.9, 0.2, s0=s, imu=False)
    assert p.waiting == 1  # 0.98 m past the window
    drive(p, t_hi + 4.9, t_hi + 5.2, 0.2, s0=s, imu=False)
    assert p.waiting == 0 and p.skipped == Counter({SKIP_EXPIRED: 1})


def test_a_robot_standing_still_gives_not_moving_within_a_quarter_second():
    p = pairer()
    labs, _ = drive(p, 0.0, 1.0, 0.0, s0=4.0, frames=[0.5])
    assert p.waiting == 0 and labs == [] and p.skipped == Counter({SKIP_NOT_MOVING: 1})
    p = pairer()
    drive(p, 0.0, 0.74, 0.0, frames=[0.5])  # no odometry at 0.75 s yet
    assert p.waiting == 1


def test_an_imu_gap_inside_a_window_skips_that_frame_only():
    p = pairer()
    # the window of a frame at 5 s: origin from s + 0.30 to s + 0.82 m, at 0.2 m/s from 6.5 s to 9.1 s
    labs, _ = drive(p, 0.0, 8.0, 0.2, frames=[1.0, 5.0], imu_rate=100.0)
    gap_free = [lab.frame_id for lab in labs]
    assert gap_free == [(0.0, 0)]
    rest, _ = drive(p, 8.0, 16.0, 0.2, s0=1.6, imu_rate=12.5)  # 0.08 s spacing > max_imu_gap 0.05 s
    rest += p.finish()
    assert rest == [] and p.skipped == Counter({SKIP_IMU_GAP: 1})


def test_the_label_is_the_motion_stage_on_the_window():
    p = pairer()
    labs, _ = drive(p, 0.0, 10.0, 0.2, frames=[1.0], az=lambda t: 1.0 + (0.3 if 3.0 <= t < 3.3 else 0.0))
    (lab,) = labs
    # frame at 1 s, s = 0.2 m: window s in [0.504, 1.024] m, crossed from 2.52 s to 5.12 s; the bump is inside
    assert lab.y == pytest.approx(0.3, abs=1e-12) and lab.speed == pytest.approx(0.2, abs=1e-9)
    assert 2.519 < lab.t_window_start < 2.54 and 5.10 < lab.t_window_end < 5.121 and lab.s == pytest.approx(0.2)


def test_memory_stays_bounded_over_long_drives_and_long_stops():
    p = pairer(horizon=5.0, expire_time=20.0)
    labs, s = drive(p, 0.0, 300.0, 0.2, frames=list(np.arange(1.0, 300.0, 0.5)))
    sizes = p.buffered()
    assert len(labs) > 580 and p.skipped == Counter()
    # 5 s of odometry (20 Hz) and IMU (100 Hz), a sample before, and the 0.25 s a frame holds after its
    # stamp; a frame waits about 4.1 s (its window's far end, 0.82 m ahead, at 0.2 m/s)
    assert sizes["odometry"] <= 110 and sizes["imu"] <= 530 and sizes["waiting"] <= 9
    waiting = p.waiting
    # parked for 5 minutes, frames taken as it stops and while it stands: none is labelled, all expire; the
    # IMU inside the windows the stop interrupts is kept until they expire (20 s at 100 Hz)
    stop, _ = drive(p, 300.0, 600.0, 0.0, s0=s, frames=list(np.arange(300.0, 302.0, 0.5)))
    sizes = p.buffered()
    assert stop == [] and p.waiting == 0 and sum(p.skipped.values()) == waiting + 4
    assert p.skipped[SKIP_EXPIRED] >= waiting and set(p.skipped) == {SKIP_EXPIRED, SKIP_NOT_MOVING}
    assert sizes["odometry"] <= 110 and sizes["imu"] <= 530 and sizes["capacity"] <= 1024 + 4096
    capacity = sizes["capacity"]
    # the same again: the arrays grow no further
    labs, s = drive(p, 600.0, 700.0, 0.2, s0=s, frames=list(np.arange(600.0, 700.0, 0.5)))
    stop, _ = drive(p, 700.0, 1000.0, 0.0, s0=s, frames=list(np.arange(700.0, 702.0, 0.5)))
    assert len(labs) > 180 and stop == [] and p.waiting == 0 and p.buffered()["capacity"] == capacity


def test_a_frame_older_than_what_is_kept_is_counted_not_mislabelled():
    p = pairer(horizon=2.0)
    drive(p, 0.0, 20.0, 0.2)
    assert p.add_frame(10.0, "old") == [] and p.skipped == Counter({SKIP_LATE: 1})


# -- bad input --------------------------------------------------------------------------------------
@pytest.mark.parametrize("stream", ["frame", "odometry", "imu"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "1.0", None, 0.5])
def test_bad_stamps_are_refused_naming_the_stream(stream, bad):
    p = pairer()
    add = {"frame": lambda t: p.add_frame(t, 1), "odometry": lambda t: p.add_odometry(t, 0.0)}
    add["imu"] = lambda t: p.add_imu(t, 1.0)
    add[stream](1.0)
    with pytest.raises(InputError, match=f"^{stream}: stamp") as e:
        add[stream](bad)
    assert e.value.source == stream
    add[stream](1.0)  # the stream goes on at its last stamp


def test_bad_values_and_states_are_refused():
    p = pairer()
    p.add_odometry(1.0, 2.0)
    with pytest.raises(InputError, match="^odometry: s=1.5 m at stamp 2.0 s is below the previous"):
        p.add_odometry(2.0, 1.5)
    with pytest.raises(InputError, match="^odometry: s=nan"):
        p.add_odometry(2.0, float("nan"))
    with pytest.raises(InputError, match="^imu: az=inf"):
        p.add_imu(2.0, float("inf"))
    assert p.add_odometry(1.0, 3.0) == [] and p.repeated_odometry == 1  # same stamp: ignored
    p.finish()
    with pytest.raises(RuntimeError, match="finish"):
        p.add_imu(3.0, 1.0)
    for options, name in (
        ({"expire_time": 0}, "expire_time"),
        ({"horizon": float("nan")}, "horizon"),
        ({"min_speed": -1}, "min_speed"),
        ({"window": "hull"}, "window"),
    ):
        with pytest.raises(ConfigError, match=name):
            pairer(**options)
    with pytest.raises(ConfigError, match="z_far > z_near"):
        StreamPairer(0.5, 0.4, 0.27, build_motion("amplitude"), 100.0)
