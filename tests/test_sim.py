"""Tests of the simulator (tcp.sim): determinism, the log round trip, the IMU at rest, the rolling
envelope, the camera geometry of rendered frames, the ground truth, and the vibration contrast that
makes the method meaningful."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tcp.data.runlog import read_runlog
from tcp.data.truth import Truth, read_truth, roi_ground_truth
from tcp.core.errors import ConfigError
from tcp.core.io import read_csv
from tcp.robot.camera import thesis_calibration
from tcp.robot.geometry import RobotGeometry
from tcp.sim import SimConfig, sim_small_config, simulate_run
from tcp.sim.dynamics import accelerometer, rolling_envelope, static_equilibrium, time_at_travel, travel
from tcp.sim.render import Renderer, camera_pose
from tcp.sim.simulate import run_motion, wheel_layout
from tcp.sim.terrain import TerrainWorld

pytestmark = pytest.mark.slow  # simulated runs rendered and driven end to end

ROI_X = [[-0.25, -0.15], [0.15, 0.25]]


def tiny(**kw):
    base = dict(n_runs=1, frames_per_run=4, lateral_extent=2.6)
    base.update(kw)
    return SimConfig(**base)


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim")
    a = simulate_run(tiny(), 0, root / "a")
    b = simulate_run(tiny(), 0, root / "b")
    c = simulate_run(tiny(seed=1), 0, root / "c")
    return a, b, c


# -- determinism and the log round trip ------------------------------------------------------------
def test_same_seed_gives_identical_logs_and_different_seed_differs(tiny_runs):
    a, b, c = tiny_runs
    for name in ("imu.csv", "wheels.csv", "frames.csv", "truth/artifacts.csv", "truth/frames.csv", "truth/terrain.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    for f in sorted((a / "images").iterdir()):
        assert f.read_bytes() == (b / "images" / f.name).read_bytes(), f.name
    assert (a / "imu.csv").read_bytes() != (c / "imu.csv").read_bytes()
    assert (a / "images" / "000000.jpg").read_bytes() != (c / "images" / "000000.jpg").read_bytes()


def test_read_runlog_reads_the_simulated_run_back(tiny_runs):
    run = read_runlog(tiny_runs[0])
    cfg = tiny()
    assert len(run.frame_id) == cfg.frames_per_run
    assert run.imu_rate == pytest.approx(100.0, rel=1e-6)
    assert np.all(np.diff(run.frame_t) > 0) and np.all(np.diff(run.imu_t) > 0)
    img = run.load_image(0)
    assert img.shape == (1080, 1920, 3) and img.dtype == np.uint8
    # frame i is taken when the true origin reaches first_frame_z + i * frame_spacing
    truth = read_truth(tiny_runs[0])
    np.testing.assert_allclose(truth.frames["z_true"], cfg.first_frame_z + cfg.frame_spacing * np.arange(4))
    np.testing.assert_allclose(run.frame_t, truth.frames["t"], atol=2e-6)
    # wheel odometry: within 2 % of the true travel at each frame
    z_odo = np.interp(run.frame_t, run.odom_t, run.odom_z)
    np.testing.assert_allclose(z_odo, truth.frames["z_true"], rtol=0.02)


def test_imu_at_rest_matches_the_thesis_statistics(tiny_runs):
    cfg = tiny()
    run = read_runlog(tiny_runs[0])
    rest = run.imu_az[run.imu_t < cfg.rest_duration - 0.05]
    assert rest.size >= 150
    assert abs(rest.mean() - (1.0 + cfg.imu_bias_g)) < 0.02
    assert abs(rest.std() - cfg.imu_noise_g) < 0.005
    assert np.all(np.abs(run.imu_az) <= cfg.imu_clip_g)


# -- dynamics ----------------------------------------------------------------------------------------
def test_rolling_envelope_flat_and_spike():
    r, dz = 0.105, 0.001
    np.testing.assert_allclose(rolling_envelope(np.zeros(500), dz, r), r)
    h, i0 = 0.05, 250
    prof = np.zeros(501)
    prof[i0] = h
    env = rolling_envelope(prof, dz, r)
    d = np.abs(np.arange(501) - i0) * dz
    expect = np.where(d <= r, np.maximum(h + np.sqrt(np.clip(r * r - d * d, 0, None)), r), r)
    np.testing.assert_allclose(env, expect, atol=1e-12)
    assert env[i0] == pytest.approx(h + r)
    assert env[i0 + 30] == pytest.approx(h + np.sqrt(r * r - 0.03**2))
    # a step of height h: the centre climbs and stays at h + r on top
    step = np.where(np.arange(501) >= 250, h, 0.0)
    env = rolling_envelope(step, dz, r)
    assert env[0] == pytest.approx(r) and env[-1] == pytest.approx(h + r)
    assert np.all(np.diff(env) >= -1e-12)
    with pytest.raises(ValueError, match="radius"):
        rolling_envelope(prof, dz, 0.0)


def test_static_equilibrium_balances_forces_with_one_wheel_on_a_stone():
    wxz = wheel_layout(RobotGeometry())
    a = np.column_stack([np.ones(4), wxz[:, 1], -wxz[:, 0]])
    m, k = 20.0, 30000.0
    for e in (np.zeros(4), np.array([0.0, 0.0, 0.05, 0.0]), np.array([0.01, 0.002, 0.0, 0.004])):
        q = static_equilibrium(e, wxz, m, k)
        F = k * np.maximum(m * 9.80665 / (4 * k) + e - a @ q, 0.0)
        assert F.sum() == pytest.approx(m * 9.80665)
        assert abs(F @ wxz[:, 0]) < 1e-9 and abs(F @ wxz[:, 1]) < 1e-9


def test_travel_inverse():
    t = np.array([2.1, 2.3, 2.5, 10.0])
    z = travel(t, 2.0, 0.5, 0.2)
    np.testing.assert_allclose(time_at_travel(z, 2.0, 0.5, 0.2), t, atol=1e-9)


def test_stones_shake_the_body_much_more_than_uniform_terrain():
    """SPEC §2 windows on sim_small: stone ROIs give at least twice the peak-to-peak of stone-free ROIs."""
    cfg = sim_small_config()
    z_last = cfg.first_frame_z + cfg.frame_spacing * (cfg.frames_per_run - 1) + cfg.end_margin
    world = TerrainWorld(cfg, 0, -1.0, z_last + cfg.view_far + 1.0)
    t, z, v, motion, zf, tf = run_motion(cfg, world, RobotGeometry())
    ti, az = accelerometer(
        motion,
        cfg.imu_rate,
        np.random.default_rng(0),
        cfg.imu_bias_g,
        cfg.imu_noise_g,
        cfg.imu_clip_g,
        moving=v / cfg.speed,
        vibration_g=cfg.drive_vibration_g,
    )
    a = world.artifacts
    truth = Truth(
        artifacts={
            "x": a.x,
            "z": a.z,
            "radius": a.radius,
            "height": a.height,
            "length": a.length,
            "angle": a.angle,
            "kind": a.kind,
        },
        terrain=world.patches_table(),
        frames={
            "frame_id": np.arange(len(zf)),
            "z_true": zf,
            "x_true": 0 * zf,
            "t": tf,
            "pitch": 0 * zf,
            "roll": 0 * zf,
        },
    )
    g = roi_ground_truth(truth, np.arange(len(zf)), 0.439, 0.689, ROI_X)
    zt = np.interp(ti, t, z)
    amp = np.array([np.ptp(az[(zt >= zi + 0.439 - 0.135) & (zt <= zi + 0.689 + 0.135)]) for zi in zf])
    stone = g["has_artifact"].any(axis=1)
    assert 0.15 < stone.mean() < 0.6
    assert np.median(amp[stone]) >= 2.0 * np.median(amp[~stone])
    assert 0.1 < np.median(amp[~stone]) < 0.8


# -- rendering ---------------------------------------------------------------------------------------
def _flat_world():
    cfg = SimConfig(
        terrain_types=["asphalt"],
        terrain_rms_height=[0.0],
        terrain_hurst=[0.8],
        terrain_artifact_scale=[0.0],
        terrain_root_fraction=[0.0],
        artifact_track_rate=0.0,
        artifact_field_density=0.0,
        sensor_noise=0.0,
        lateral_extent=2.6,
    )
    world = TerrainWorld(cfg, 0, -1.0, 6.0)
    cal = thesis_calibration()
    ren = Renderer(cfg, cal, world)
    for name in ren.tex:
        ren.tex[name][:] = 1.0  # featureless
    return cfg, world, cal, ren


def _put_marker(world, x, z, radius=0.008):
    t = int(np.floor(z / world.T))
    tile = world.tile(t)
    zz = tile.z0 + world.dx * np.arange(tile.height.shape[0])
    X, Z = np.meshgrid(world.x_grid, zz)
    tile.channels[2][(X - x) ** 2 + (Z - z) ** 2 <= radius**2] = 0.0  # albedo 0: a dark dot on the ground


def _dark_centroid(img):
    g = img.astype(float).mean(axis=2)
    dark = g < 0.5 * np.median(g)
    v, u = np.nonzero(dark)
    assert u.size > 10, "marker not found"
    return np.array([u.mean(), v.mean()])


@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.0), (0.01, 0.03, -0.02)])
def test_rendered_ground_marker_lands_where_the_camera_projects_it(pose):
    cfg, world, cal, ren = _flat_world()
    xm, zm = 0.2, 1.0
    _put_marker(world, xm, zm)
    heave, pitch, roll = pose
    img = ren.render(0.0, 0.0, heave, pitch, roll)
    C, R = camera_pose(cal, 0.0, 0.0, heave, pitch, roll)
    moved = dataclasses.replace(cal, C=C, R=R)
    uv = moved.project([[xm, 0.0, zm]])[0]
    np.testing.assert_allclose(_dark_centroid(img), uv, atol=3.0)
    if pitch:  # the body's pose matters: the rest-pose projection is far off
        assert np.linalg.norm(cal.project([[xm, 0.0, zm]])[0] - uv) > 20


def test_flat_featureless_frame_is_uniform_and_stone_stands_out():
    cfg, world, cal, ren = _flat_world()
    img = ren.render(0.0, 0.0, 0.0, 0.0, 0.0).astype(float)
    assert img.std(axis=(0, 1)).max() < 4.0  # only the low-frequency macro albedo variation is left
    # a stone on the right wheel track in the ROI: its pixels differ strongly (shading, albedo)
    cfg2 = dataclasses.replace(cfg, artifact_track_rate=0.0)
    w2 = TerrainWorld(cfg2, 0, -1.0, 6.0)
    from tcp.sim.terrain import Artifacts

    w2.artifacts = Artifacts(
        kind=np.array(["stone"], object),
        x=np.array([0.2]),
        z=np.array([0.56]),
        radius=np.array([0.06]),
        height=np.array([0.06]),
        length=np.zeros(1),
        angle=np.zeros(1),
        brightness=np.ones(1),
        shape=np.zeros((1, 4)),
    )
    r2 = Renderer(cfg2, cal, w2)
    for name in r2.tex:
        r2.tex[name][:] = 1.0
    img2 = r2.render(0.0, 0.0, 0.0, 0.0, 0.0).astype(float)
    u, v = cal.project([[0.2, 0.0, 0.56]])[0].astype(int)
    patch = img2[v - 60 : v + 20, u - 50 : u + 50].mean(axis=2)
    flat = img[v - 60 : v + 20, u - 50 : u + 50].mean(axis=2)
    assert patch.std() > 10 * max(flat.std(), 0.5)


# -- ground truth ------------------------------------------------------------------------------------
def test_roi_ground_truth_on_hand_placed_artifacts():
    art = {
        "id": np.arange(3),
        "kind": np.array(["stone", "root", "stone"], object),
        "x": np.array([0.2, -0.2, -0.3]),
        "z": np.array([1.55, 2.5, 3.56]),
        "radius": np.array([0.05, 0.02, 0.04]),
        "height": np.array([0.06, 0.045, 0.07]),
        "length": np.array([0.0, 0.4, 0.0]),
        "angle": np.array([0.0, 0.0, 0.0]),
    }
    ter = {
        "z_start": np.array([-5.0, 2.0]),
        "z_end": np.array([2.0, 10.0]),
        "type": np.array(["grass", "gravel"], object),
    }
    z = np.array([0.0, 1.0, 2.0, 3.0])
    fr = {"frame_id": np.arange(4), "t": z, "z_true": z, "x_true": 0 * z, "pitch": 0 * z, "roll": 0 * z}
    g = roi_ground_truth(Truth(art, ter, fr), [0, 1, 2, 3], 0.439, 0.689, ROI_X)
    np.testing.assert_array_equal(g["has_artifact"], [[False, False], [False, True], [True, False], [False, False]])
    np.testing.assert_allclose(g["max_height"], [[0, 0], [0, 0.06], [0.045, 0], [0, 0]])
    assert list(g["terrain"][:, 0]) == ["grass", "grass", "gravel", "gravel"]
    # the stone at x = -0.3 with radius 0.04 ends 1 cm short of the left ROI (x >= -0.25): not inside
    assert not g["has_artifact"][3, 0]
    with pytest.raises(ValueError, match="x_bounds"):
        roi_ground_truth(Truth(art, ter, fr), [0], 0.439, 0.689, [[0.1, 0.0], [0.15, 0.25]])
    with pytest.raises(ValueError, match="frame id"):
        roi_ground_truth(Truth(art, ter, fr), [9], 0.439, 0.689, ROI_X)


def test_truth_files_agree_with_the_log(tiny_runs):
    truth = read_truth(tiny_runs[0])
    art = read_csv(tiny_runs[0] / "truth" / "artifacts.csv", {"kind": str, "height": float})
    assert set(art["kind"]) <= {"stone", "root"}
    assert np.all((art["height"] >= 0.04) & (art["height"] <= 0.08))
    assert np.all(truth.terrain["z_end"] > truth.terrain["z_start"])


# -- configuration -----------------------------------------------------------------------------------
def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="terrain_types"):
        SimConfig(terrain_types=["lava"]).validate()
    with pytest.raises(ConfigError, match="terrain_hurst"):
        SimConfig(terrain_hurst=[0.5]).validate()
    with pytest.raises(ConfigError, match="speed"):
        SimConfig(speed=0.0).validate()
    with pytest.raises(ConfigError, match="unknown key"):
        SimConfig.from_dict({"sped": 1.0})
    cfg = SimConfig()
    assert cfg.n_runs * cfg.frames_per_run == 1300
    assert SimConfig.from_dict(cfg.to_dict()) == cfg
    small = sim_small_config()
    assert 60 <= small.n_runs * small.frames_per_run <= 80
