"""What the simulator records beside the run log for the noise floor and the reference models (issue 14,
item 5), and what the data layer makes of it: the true trajectory, a second accelerometer draw, the frame
and window times, the repeated target, the truth features of each sample, and the persistence baseline."""

from __future__ import annotations

import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from tcp.data.dataset import _form_samples, build_samples
from tcp.data.samples import Samples
from tcp.data.persistence import persistence_index, persistence_values
from tcp.data.truth import (
    ARTIFACT_STATS,
    IMU_REPEAT_FILE,
    TRAJECTORY_FILE,
    Truth,
    artifact_stats,
    read_imu_repeat,
    read_trajectory,
    read_truth,
    terrain_fractions,
    truth_feature_names,
    truth_features,
    window_ground_interval,
)
from tcp.core.errors import InputError
from tcp.core.io import read_csv, write_csv
from tcp.robot.geometry import RobotGeometry
from tcp.stages.roi import wheel_track_x_bounds

ROBOT = RobotGeometry()
Z_NEAR, Z_FAR = 0.439, 0.689
XB = wheel_track_x_bounds(ROBOT)  # left [-0.25, -0.15], right [0.15, 0.25]


# -- reading the optional files ------------------------------------------------------------------------
def _truth_folder(root, trajectory=None, repeat=None):
    td = root / "truth"
    td.mkdir(parents=True)
    write_csv(
        td / "artifacts.csv",
        {
            "id": np.array([0]),
            "kind": np.array(["stone"], object),
            "x": np.array([0.2]),
            "z": np.array([1.0]),
            "radius": np.array([0.03]),
            "height": np.array([0.05]),
            "length": np.zeros(1),
            "angle": np.zeros(1),
        },
    )
    write_csv(
        td / "terrain.csv",
        {"z_start": np.array([-5.0]), "z_end": np.array([50.0]), "type": np.array(["gravel"], object)},
    )
    write_csv(
        td / "frames.csv",
        {
            "frame_id": np.array([0]),
            "t": np.array([1.0]),
            "z_true": np.array([0.0]),
            "x_true": np.zeros(1),
            "heave": np.zeros(1),
            "pitch": np.zeros(1),
            "roll": np.zeros(1),
        },
    )
    if trajectory is not None:
        (td / TRAJECTORY_FILE).write_text(trajectory)
    if repeat is not None:
        (td / IMU_REPEAT_FILE).write_text(repeat)
    return td


def test_a_truth_folder_without_the_new_files_reads_as_absent(tmp_path):
    _truth_folder(tmp_path)
    truth = read_truth(tmp_path)
    assert truth.trajectory is None
    assert read_trajectory(tmp_path / "truth") is None
    assert read_imu_repeat(tmp_path) is None
    assert read_imu_repeat(tmp_path / "no-such-run") is None  # a log without truth/ at all
    assert Truth(truth.artifacts, truth.terrain, truth.frames).trajectory is None  # the positional constructor


def test_trajectory_and_repeat_are_read_back(tmp_path):
    _truth_folder(
        tmp_path,
        trajectory="t,z,speed\n0.0,0.0,0.0\n0.5,0.05,0.2\n1.0,0.15,0.2\n",
        repeat="t,az\n0.000000,1.01\n0.500000,1.02\n1.000000,0.99\n",
    )
    tr = read_truth(tmp_path).trajectory
    np.testing.assert_array_equal(tr["z"], [0.0, 0.05, 0.15])
    np.testing.assert_array_equal(tr["speed"], [0.0, 0.2, 0.2])
    np.testing.assert_array_equal(read_imu_repeat(tmp_path, imu_t=np.array([0.0, 0.5, 1.0])), [1.01, 1.02, 0.99])


@pytest.mark.parametrize(
    "name,text,match",
    [
        (TRAJECTORY_FILE, "t,z\n0,0\n1,1\n", r"missing column\(s\) \['speed'\]"),
        (TRAJECTORY_FILE, "t,z,speed\n0,0,0\n1,x,0\n", r"row 3, column 'z': cannot parse 'x'"),
        (TRAJECTORY_FILE, "t,z,speed\n0,0,0\n1,nan,0\n", r"row 3, column 'z': expected a finite number"),
        (
            TRAJECTORY_FILE,
            "t,z,speed\n0,0,0\n1,0.1,0.2\n1,0.2,0.2\n",
            r"rows 3-4, column 't': times must increase strictly",
        ),
        (TRAJECTORY_FILE, "t,z,speed\n", r"expected at least 2 rows, got 0"),
        (IMU_REPEAT_FILE, "t,accel\n0,1\n1,1\n", r"missing column\(s\) \['az'\]"),
        (IMU_REPEAT_FILE, "t,az\n0,1\n0,1\n", r"times must increase strictly"),
    ],
)
def test_a_malformed_file_is_an_input_error_naming_it(tmp_path, name, text, match):
    kw = {"trajectory": text} if name == TRAJECTORY_FILE else {"repeat": text}
    _truth_folder(tmp_path, **kw)
    with pytest.raises(InputError, match=match) as e:
        read_truth(tmp_path) if name == TRAJECTORY_FILE else read_imu_repeat(tmp_path)
    assert name in str(e.value)


def test_a_repeat_off_the_logged_imu_times_is_refused(tmp_path):
    _truth_folder(tmp_path, repeat="t,az\n0.000000,1.0\n0.010000,1.0\n0.020000,1.0\n")
    assert read_imu_repeat(tmp_path, imu_t=np.array([0.0, 0.01, 0.02])) is not None
    with pytest.raises(InputError, match=r"imu_repeat\.csv.*has 3 samples, the logged IMU 2"):
        read_imu_repeat(tmp_path, imu_t=np.array([0.0, 0.01]))
    match = r"imu_repeat\.csv.*row 4: t=0\.02, the logged IMU's sample there is at 0\.025; expected the same times"
    with pytest.raises(InputError, match=match):
        read_imu_repeat(tmp_path, imu_t=np.array([0.0, 0.01, 0.025]))


# -- the ground under the wheels -------------------------------------------------------------------------
def test_window_ground_interval_is_the_true_travel_widened_by_half_the_wheelbase_and_the_radius():
    traj = {"t": np.array([0.0, 2.0, 12.0]), "z": np.array([0.0, 0.0, 2.0])}  # rests, then 0.2 m/s
    lo, hi = window_ground_interval(traj, [2.5, 7.0], [5.0, 12.0], wheelbase=0.3, wheel_radius=0.1)
    np.testing.assert_allclose(lo, [0.1 - 0.25, 1.0 - 0.25])
    np.testing.assert_allclose(hi, [0.6 + 0.25, 2.0 + 0.25])
    with pytest.raises(ValueError, match="t_end spans .* outside the trajectory"):
        window_ground_interval(traj, [2.5], [30.0], 0.3, 0.1)
    with pytest.raises(ValueError, match="t_end must be >= t_start"):
        window_ground_interval(traj, [5.0], [4.0], 0.3, 0.1)


def test_terrain_fractions_known_answers():
    ter = {
        "z_start": np.array([1.0, 0.0, 3.0]),
        "z_end": np.array([3.0, 1.0, 4.0]),
        "type": np.array(["b", "a", "a"], object),
    }
    f = terrain_fractions(ter, [0.5, -2.0, 3.5, 2.0, 1.0], [3.5, 0.5, 9.0, 2.0, 3.0], ["a", "b", "c"])
    np.testing.assert_allclose(
        f,
        [
            [1 / 3, 2 / 3, 0.0],  # 0.5 m + 0.5 m of a, 2 m of b
            [1.0, 0.0, 0.0],  # before the first patch: the first patch's type
            [1.0, 0.0, 0.0],  # past the last: the last's
            [0.0, 1.0, 0.0],  # an empty interval: the type at its point
            [0.0, 1.0, 0.0],
        ],
    )
    assert f.sum(axis=1) == pytest.approx(np.ones(5))


def _planted_truth():
    """Frame 0 at z = 0 (t = 10 s), frame 1 at z = 5 (t = 35 s), driving at 0.2 m/s from t = 10 s.

    * stone A: left track, inside frame 0's ROI [0.439, 0.689] (so inside its wheel window too)
    * stone B: right track at z = 0.35: behind the ROI but inside the wheels' interval
    * root C: across the right track at z = 0.9: past the ROI, inside the wheels' interval
    * stone D: between the tracks (x = 0) at z = 0.55: under neither wheel
    * stone E: right track at z = 3.0: beyond frame 0's window, before frame 1's
    """
    art = {
        "id": np.arange(5),
        "kind": np.array(["stone", "stone", "root", "stone", "stone"], object),
        "x": np.array([-0.2, 0.2, 0.2, 0.0, 0.2]),
        "z": np.array([0.55, 0.35, 0.9, 0.55, 3.0]),
        "radius": np.array([0.03, 0.04, 0.015, 0.03, 0.05]),
        "height": np.array([0.05, 0.07, 0.03, 0.08, 0.06]),
        "length": np.array([0.0, 0.0, 0.4, 0.0, 0.0]),
        "angle": np.array([0.0, 0.0, 0.1, 0.0, 0.0]),
    }
    ter = {
        "z_start": np.array([-5.0, 1.0]),
        "z_end": np.array([1.0, 50.0]),
        "type": np.array(["gravel", "grass"], object),
    }
    fr = {
        "frame_id": np.array([0, 1]),
        "t": np.array([10.0, 35.0]),
        "z_true": np.array([0.0, 5.0]),
        "x_true": np.zeros(2),
        "heave": np.zeros(2),
        "pitch": np.zeros(2),
        "roll": np.zeros(2),
    }
    tt = np.linspace(0.0, 80.0, 8001)
    traj = {"t": tt, "z": 0.2 * np.clip(tt - 10.0, 0.0, None), "speed": np.where(tt > 10.0, 0.2, 0.0)}
    return Truth(art, ter, fr, trajectory=traj)


def _window_times(truth, z_near=Z_NEAR, z_far=Z_FAR):
    """The wheels window of each frame (origin from z + z_near - b/2 to z + z_far + b/2), as times."""
    half = 0.5 * ROBOT.wheelbase
    z = truth.frames["z_true"]
    return 10.0 + (z + z_near - half) / 0.2, 10.0 + (z + z_far + half) / 0.2


def test_planted_artifacts_land_in_their_track_and_interval():
    truth = _planted_truth()
    ts, te = _window_times(truth)
    types = ["grass", "gravel"]
    X = truth_features(truth, [0, 1], ts, te, Z_NEAR, Z_FAR, XB, ROBOT.wheelbase, ROBOT.wheel_radius, types)
    names = truth_feature_names(types)
    assert X.shape == (2, 2, len(names)) == (2, 2, 2 * 2 + 4 * len(ARTIFACT_STATS))
    col = {n: j for j, n in enumerate(names)}
    # frame 0's wheel interval: [0.439 - 0.27 - 0.105, 0.689 + 0.27 + 0.105] = [0.064, 1.064]
    left, right = X[0, 0], X[0, 1]
    assert left[col["own.roi.n_artifacts"]] == 1 and left[col["own.roi.max_height"]] == pytest.approx(0.05)
    assert left[col["own.wheels.n_artifacts"]] == 1 and left[col["own.wheels.max_radius"]] == pytest.approx(0.03)
    # the right track: B (behind the ROI) and C (the root past it; its capsule spans x 0.001..0.399, z 0.865..0.935)
    assert left[col["other.roi.n_artifacts"]] == 0
    assert left[col["other.wheels.n_artifacts"]] == 2 and left[col["other.wheels.n_roots"]] == 1
    assert left[col["other.wheels.max_height"]] == pytest.approx(0.07)
    assert left[col["other.wheels.sum_height"]] == pytest.approx(0.10)
    assert left[col["other.wheels.max_radius"]] == pytest.approx(0.04)
    # seen from the right track, own and other swap; the terrain columns are the frame's
    n_terr = 2 * len(types)
    np.testing.assert_array_equal(right[:n_terr], left[:n_terr])
    k = 2 * len(ARTIFACT_STATS)
    np.testing.assert_array_equal(right[n_terr : n_terr + k], left[n_terr + k :])
    np.testing.assert_array_equal(right[n_terr + k :], left[n_terr : n_terr + k])
    # stone D between the tracks is under neither wheel; stone E lies between frame 0's and frame 1's windows
    assert X[1, :, n_terr:].sum() == 0
    # terrain: frame 0's wheel interval [0.064, 1.064] is 0.936 m gravel, 0.064 m grass; its ROI all gravel
    assert left[col["wheels.terrain.gravel"]] == pytest.approx(0.936, abs=1e-6)
    assert left[col["wheels.terrain.grass"]] == pytest.approx(0.064, abs=1e-6)
    assert left[col["roi.terrain.gravel"]] == 1.0 and X[1, 0, col["roi.terrain.grass"]] == 1.0


def test_a_window_reaching_a_stone_counts_it_and_the_roi_alone_does_not():
    truth = _planted_truth()
    ts, te = _window_times(truth)
    # frame 0's window made 2 m longer: now it reaches stone E (right track, z = 3.0)
    X = truth_features(
        truth, [0], ts[:1], te[:1] + 10.0, Z_NEAR, Z_FAR, XB, ROBOT.wheelbase, ROBOT.wheel_radius, ["gravel"]
    )
    col = {n: j for j, n in enumerate(truth_feature_names(["gravel"]))}
    assert X[0, 1, col["own.wheels.n_artifacts"]] == 3 and X[0, 1, col["own.roi.n_artifacts"]] == 0
    assert X[0, 1, col["own.wheels.max_radius"]] == pytest.approx(0.05)


def test_truth_features_need_a_trajectory_and_known_frames():
    truth = _planted_truth()
    ts, te = _window_times(truth)
    args = (Z_NEAR, Z_FAR, XB, ROBOT.wheelbase, ROBOT.wheel_radius, ["gravel"])
    with pytest.raises(ValueError, match=r"frame id\(s\) \[7\] not in the ground truth"):
        truth_features(truth, [7], ts[:1], te[:1], *args)
    with pytest.raises(ValueError, match="no trajectory"):
        truth_features(Truth(truth.artifacts, truth.terrain, truth.frames), [0], ts[:1], te[:1], *args)


def test_artifact_stats_of_an_empty_table_and_no_rectangles():
    empty = {k: np.zeros(0) for k in ("x", "z", "radius", "height", "length", "angle")} | {"kind": np.zeros(0, object)}
    np.testing.assert_array_equal(artifact_stats(empty, [0.0], [1.0], [0.0], [1.0]), np.zeros((1, len(ARTIFACT_STATS))))
    assert artifact_stats(_planted_truth().artifacts, [], [], [], []).shape == (0, len(ARTIFACT_STATS))


# -- samples: the new fields, per ROI and per frame ------------------------------------------------------
def _fake_outputs(F, start=0):
    fid = np.arange(start, start + F)
    return {
        "frame_id": fid,
        "s": 0.5 * fid,
        "t": 2.0 + 2.5 * fid,
        "t_window_start": 4.0 + 2.5 * fid,
        "t_window_end": 6.0 + 2.5 * fid,
        "speed": 0.2 + 0.01 * fid,
        "y": 0.1 * fid,
        "y_repeat": 0.1 * fid + 0.01,
        "top_cd": np.zeros((F, 2, 3), np.float32),
        "roi_pixels": np.full((F, 2), 10),
        "X": np.arange(F * 2.0).reshape(F, 2, 1),
    }


@pytest.mark.parametrize("combine", ["none", "concat", "max"])
def test_samples_carry_the_times_the_repeat_and_the_truth_features(combine):
    desc = SimpleNamespace(trainable=False, dim=1, feature_names=lambda: ["f"])
    runs = [SimpleNamespace(name="r0"), SimpleNamespace(name="r1")]
    outs = [_fake_outputs(3), _fake_outputs(0)]  # a run with every frame skipped
    tX = [np.arange(3 * 2 * 4.0).reshape(3, 2, 4), np.zeros((0, 2, 4))]
    report = {"skipped": {}, "notes": {}}
    s = _form_samples(
        [(r, o, None) for r, o in zip(runs, outs)], {"descriptor": desc}, combine, report, truth_X=tX, truth_types=[]
    )
    reps = 2 if combine == "none" else 1
    assert len(s) == 3 * reps
    np.testing.assert_array_equal(s.t, np.repeat(outs[0]["t"], reps))
    np.testing.assert_array_equal(s.t_window_end, np.repeat(outs[0]["t_window_end"], reps))
    np.testing.assert_array_equal(s.y_repeat, np.repeat(outs[0]["y_repeat"], reps))
    np.testing.assert_array_equal(s.speed, np.repeat(outs[0]["speed"], reps))  # the window speed, per sample
    if combine == "none":  # row 2f + side is frame f seen from that side
        np.testing.assert_array_equal(s.truth_X, tX[0].reshape(6, 4))
        assert s.truth_feature_names[0].startswith("own.")
    else:  # one row per frame: left, then right
        np.testing.assert_array_equal(s.truth_X, tX[0][:, 0])
        assert s.truth_feature_names[:5] == [f"left.wheels.{n}" for n in ARTIFACT_STATS]
        assert s.truth_feature_names[10:15] == [f"right.wheels.{n}" for n in ARTIFACT_STATS]
    sub = s.take([2, 0])
    np.testing.assert_array_equal(sub.t, s.t[[2, 0]])
    np.testing.assert_array_equal(sub.y_repeat, s.y_repeat[[2, 0]])
    np.testing.assert_array_equal(sub.speed, s.speed[[2, 0]])
    np.testing.assert_array_equal(sub.truth_X, s.truth_X[[2, 0]])
    assert sub.truth_feature_names == s.truth_feature_names
    # without truth features: None and no names
    s2 = _form_samples([(r, o, None) for r, o in zip(runs, outs)], {"descriptor": desc}, combine, report)
    assert s2.truth_X is None and s2.truth_feature_names == [] and s2.take([0]).truth_X is None


def test_samples_built_elsewhere_get_unknown_times_and_repeats():
    n = 4
    s = Samples(
        X=np.zeros((n, 1)),
        y=np.zeros(n),
        run=np.full(n, "r", object),
        frame_id=np.repeat(np.arange(2), 2),
        side=np.tile([0, 1], 2),
        s=np.zeros(n),
        top_cd=np.zeros((n, 2, 1), np.float32),
        roi_pixels=np.ones((n, 2)),
        truth_artifact=np.zeros(n, bool),
        truth_terrain=np.full(n, "", object),
        has_truth=False,
        feature_names=["x"],
    )
    for a in (s.t, s.t_window_end, s.y_repeat, s.take([1, 2]).y_repeat):
        assert a.dtype == np.float64 and np.isnan(a).all()
    assert s.t.shape == (n,) and s.truth_X is None and s.truth_feature_names == []


# -- persistence -------------------------------------------------------------------------------------------
def test_persistence_known_answers():
    # two runs, interleaved; two ROI rows per frame in run a; run b's first frame has nothing finished
    run = np.array(["a", "a", "b", "a", "a", "b", "a", "a", "b"], object)
    t = np.array([1.0, 1.0, 0.0, 2.0, 2.0, 3.0, 3.0, 3.0, 9.0])
    te = np.array([1.8, 1.8, 2.9, 3.0, 3.0, 5.0, 4.5, 4.5, 9.5])
    y = np.array([0.1, 0.1, 0.7, 0.2, 0.2, 0.8, 0.3, 0.3, 0.9])
    j = persistence_index(run, t, te)
    # a's frame at t=1: nothing ended yet; at t=2: the t=1 frame's window (ended 1.8);
    # at t=3: the t=2 frame's window ended exactly at 3.0 (at or before counts), its later row on ties.
    # b's frame at t=0: nothing; at t=3: the t=0 frame's (ended 2.9; a's windows never count); at t=9: the t=3 frame's
    assert j.tolist() == [-1, -1, -1, 1, 1, 2, 4, 4, 5]
    want = [np.nan, np.nan, np.nan, 0.1, 0.1, 0.7, 0.2, 0.2, 0.8]
    np.testing.assert_array_equal(persistence_values(run, t, te, y), want)
    # order of the rows does not matter
    p = np.random.default_rng(0).permutation(run.size)
    np.testing.assert_array_equal(persistence_values(run[p], t[p], te[p], y[p]), persistence_values(run, t, te, y)[p])
    with pytest.raises(ValueError, match=r"t_window_end must have one value per sample \(9\), got 2"):
        persistence_index(run, t, te[:2])
    with pytest.raises(ValueError, match=r"y must have one value per sample \(9\), got 1"):
        persistence_values(run, t, te, y[:1])
    with pytest.raises(ValueError, match="non-finite"):
        persistence_index(run, np.full(9, np.nan), te)


# -- on a simulated run --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sim():
    """data=sim_small (1 run, 72 frames: the data set test_sim_meaningful uses), its samples per ROI and per frame."""
    from tcp.data.sources import resolve_runs
    from tests.helpers import sim_small_pipeline

    stages, cfgs, pairing = sim_small_pipeline()
    runs = resolve_runs({"source": "sim", "preset": "small", "sim": {}}, progress=False)
    s = build_samples(runs, stages, cfgs, pairing, progress=False)
    concat = build_samples(runs, stages, cfgs, {**pairing, "combine": "concat"}, progress=False)
    return {"runs": runs, "samples": s, "concat": concat, "stages": stages, "cfgs": cfgs, "pairing": pairing}


@pytest.mark.slow
def test_the_logged_imu_is_the_first_draw_and_the_repeat_a_second_one(sim):
    """Recompute both draws from the run's own config: the logged IMU is stream _P_IMU (bias, then vibration
    and noise, as before the repeat existed), the repeat the same motion and bias with stream _P_IMU_REPEAT."""
    import yaml

    from tcp.data.runlog import read_runlog
    from tcp.robot.geometry import RobotGeometry
    from tcp.sim.config import SimConfig
    from tcp.sim.dynamics import accelerometer
    from tcp.sim.simulate import _P_IMU, _P_IMU_REPEAT, run_motion
    from tcp.sim.terrain import TerrainWorld

    root = sim["runs"][0]
    meta = yaml.safe_load((root / "run.yaml").read_text())["simulator"]
    cfg, k = SimConfig.from_dict(meta["config"]), meta["run_index"]
    robot = RobotGeometry.from_dict(yaml.safe_load((root / "run.yaml").read_text())["robot"])
    z_last = cfg.first_frame_z + cfg.frame_spacing * (cfg.frames_per_run - 1) + cfg.end_margin
    world = TerrainWorld(cfg, k, -1.0, z_last + cfg.view_far + 1.0)
    t, z, v, motion, _, _ = run_motion(cfg, world, robot)
    rng = np.random.default_rng([cfg.seed, k, _P_IMU])
    bias = cfg.imu_bias_g + cfg.imu_bias_run_std_g * rng.standard_normal()
    kw = dict(moving=v / cfg.speed, vibration_g=cfg.drive_vibration_g)
    t_imu, az1 = accelerometer(motion, cfg.imu_rate, rng, bias, cfg.imu_noise_g, cfg.imu_clip_g, **kw)
    _, az2 = accelerometer(
        motion,
        cfg.imu_rate,
        np.random.default_rng([cfg.seed, k, _P_IMU_REPEAT]),
        bias,
        cfg.imu_noise_g,
        cfg.imu_clip_g,
        **kw,
    )
    logged = read_csv(root / "imu.csv", {"t": str, "az": str})
    repeat = read_csv(root / "truth" / IMU_REPEAT_FILE, {"t": str, "az": str})
    assert logged["az"].tolist() == ["%.6f" % a for a in az1]  # bit for bit, as written
    assert repeat["az"].tolist() == ["%.6f" % a for a in az2]
    assert repeat["t"].tolist() == logged["t"].tolist()
    # at rest the two differ by two independent white noises only: mean 0 (same bias), std sqrt(2) * noise
    run = read_runlog(root)
    a2 = read_imu_repeat(root, run.imu_t)
    rest = run.imu_t < cfg.rest_duration - 0.05
    d = run.imu_az[rest] - a2[rest]
    assert abs(d.mean()) < 4 * d.std() / np.sqrt(d.size)
    assert d.std() == pytest.approx(np.sqrt(2) * cfg.imu_noise_g, rel=0.15)
    # the trajectory: the true travel at the IMU times, through each frame's true position
    tr = read_truth(root).trajectory
    np.testing.assert_allclose(tr["t"], t_imu, atol=1e-9)
    fr = read_truth(root).frames
    np.testing.assert_allclose(np.interp(fr["t"], tr["t"], tr["z"]), fr["z_true"], atol=2e-4)  # 0.2 m/s x 1 ms
    assert np.all(np.diff(tr["z"]) >= 0) and tr["speed"].max() == pytest.approx(cfg.speed)


@pytest.mark.slow
def test_the_repeat_target_gives_a_noise_floor_well_below_the_spread(sim):
    s = sim["samples"]
    y, y2 = s.y[s.side == 0], s.y_repeat[s.side == 0]  # one row per frame
    assert np.isfinite(y2).all() and y.size >= 60
    d = y - y2
    assert abs(d.mean()) < 3 * d.std(ddof=1) / np.sqrt(d.size)
    floor = np.sqrt(np.mean(d**2) / 2)
    print(
        f"\nsim_small: {y.size} frames, std(y) = {y.std():.4f} g, floor.rmse = {floor:.4f} g, "
        f"mean(y - y_repeat) = {d.mean():+.4f} g"
    )
    assert 0 < floor < 0.25 * y.std()


@pytest.mark.slow
def test_times_bound_the_window_and_truth_features_match_the_roi_truth(sim):
    s = sim["samples"]
    assert np.all(s.t < s.t_window_end)  # the window lies ahead of the frame
    names = s.truth_feature_names
    assert s.truth_X.shape == (len(s), len(names)) and 20 <= len(names) <= 40
    col = {n: j for j, n in enumerate(names)}
    # the ROI's own count is the ROI truth the data set already had (the same rectangle and overlap test)
    np.testing.assert_array_equal(s.truth_X[:, col["own.roi.n_artifacts"]] > 0, s.truth_artifact)
    assert 10 <= s.truth_artifact.sum() <= len(s) - 10
    # the whole wheel window holds the ROI: it counts at least the ROI's artifacts, and follows them
    assert np.all(s.truth_X[:, col["own.wheels.n_artifacts"]] >= s.truth_X[:, col["own.roi.n_artifacts"]])
    r = np.corrcoef(s.truth_artifact, s.truth_X[:, col["own.wheels.n_artifacts"]])[0, 1]
    print(f"\ncorr(truth_artifact, own.wheels.n_artifacts) = {r:.2f}")
    assert r > 0.3
    # each row's terrain shares sum to one over the data set's types
    for scope in ("wheels", "roi"):
        cols = [j for n, j in col.items() if n.startswith(f"{scope}.terrain.")]
        np.testing.assert_allclose(s.truth_X[:, cols].sum(axis=1), 1.0)
    # per frame: left then right, the per-ROI rows' left view
    c = sim["concat"]
    np.testing.assert_array_equal(c.truth_X, s.truth_X[s.side == 0])
    assert c.truth_feature_names[len(names) - 20 : len(names) - 15] == [f"left.wheels.{n}" for n in ARTIFACT_STATS]
    np.testing.assert_array_equal(c.y_repeat, s.y_repeat[s.side == 0])


@pytest.mark.slow
def test_persistence_on_a_simulated_run_is_an_earlier_finished_window(sim):
    s = sim["samples"]
    j = persistence_index(s.run, s.t, s.t_window_end)
    has = j >= 0
    assert has.mean() > 0.9
    assert np.all(s.frame_id[j[has]] != s.frame_id[has])  # never the frame's own window
    assert np.all(s.t_window_end[j[has]] <= s.t[has])
    # a window ends when the origin is z_far + b/2 = 0.824 m past its frame; frames come every 0.5 m: the
    # latest finished is two frames back (1.0 m >= 0.824 m, 0.5 m is not), when no frame was skipped
    assert set(np.unique(s.frame_id)) == set(range(s.frame_id.min(), s.frame_id.max() + 1))
    np.testing.assert_array_equal(s.frame_id[j[has]], s.frame_id[has] - 2)
    np.testing.assert_array_equal(persistence_values(s.run, s.t, s.t_window_end, s.y)[has], s.y[j[has]])


@pytest.mark.slow
def test_a_run_without_the_new_truth_files_or_without_truth_builds(sim, tmp_path):
    """An older simulator's run (truth/ without trajectory and repeat) and a real robot's (no truth/):
    NaN repeats and no truth features, never a crash; a broken repeat is an error naming it."""
    root = sim["runs"][0]
    stages, cfgs, pairing = sim["stages"], sim["cfgs"], sim["pairing"]

    def short_copy(dst):  # the first 6 frames of the run, as a run log of its own
        shutil.copytree(root, dst, ignore=shutil.ignore_patterns("images"))
        (dst / "images").mkdir()
        lines = (root / "frames.csv").read_text().splitlines()[:7]
        (dst / "frames.csv").write_text("\n".join(lines) + "\n")
        for line in lines[1:]:
            f = line.split(",")[-1]
            shutil.copy(root / f, dst / f)
        return dst

    old = short_copy(tmp_path / "old")
    (old / "truth" / TRAJECTORY_FILE).unlink()
    (old / "truth" / IMU_REPEAT_FILE).unlink()
    s = build_samples([old], stages, cfgs, pairing, workers=1, progress=False)
    assert len(s) > 0 and np.isnan(s.y_repeat).all() and s.truth_X is None and s.has_truth
    assert np.isfinite(s.t).all() and np.isfinite(s.t_window_end).all()
    real = short_copy(tmp_path / "real")
    shutil.rmtree(real / "truth")
    s = build_samples([real], stages, cfgs, pairing, workers=1, progress=False)
    assert len(s) > 0 and np.isnan(s.y_repeat).all() and s.truth_X is None and not s.has_truth
    broken = short_copy(tmp_path / "broken")
    text = (broken / "truth" / IMU_REPEAT_FILE).read_text().splitlines()
    (broken / "truth" / IMU_REPEAT_FILE).write_text("\n".join(text[:-5]) + "\n")  # five samples short
    with pytest.raises(InputError, match=r"imu_repeat\.csv.*samples, the logged IMU"):
        build_samples([broken], stages, cfgs, pairing, workers=1, progress=False)
