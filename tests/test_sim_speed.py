"""The simulator varies the speed (issue 17, items 1 and 2): the speed fields and their errors, the draw per
run and the smooth change within a run, the general (integrated) drive against the closed forms, the
default and the thesis unchanged, and, on a simulated run whose speed changes within its windows, the
window speed from odometry against the true mean speed, from a run log and from a ROS bag alike."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from tcp.core import plugins
from tcp.cli import conf_dir
from tcp.core.errors import ConfigError
from tcp.robot.geometry import RobotGeometry
from tcp.sim import SimConfig, sim_small_config, sim_speed_config
from tcp.sim.config import SPEED_FIELDS
from tcp.sim.dynamics import (
    SpeedProfile,
    speed_profile,
    time_at_travel,
    time_at_travel_on_grid,
    travel,
    travel_on_grid,
)
from tcp.sim.simulate import drive_profile, run_motion
from tcp.sim.source import sim_config
from tcp.sim.terrain import TerrainWorld

plugins.register_stages(conf_dir())  # the stage and schema configs the train config composes from
Z_NEAR, Z_FAR = 0.439, 0.689  # the default ROI's ground interval (tcp.stages.roi.WheelTrackRoi, thesis camera)


def varying(**kw) -> SimConfig:
    """A small world whose speed changes strongly within a window: base in [0.15, 0.35] m/s, +-50 % over 2 m."""
    base = dict(frames_per_run=12, speed_range=[0.15, 0.35], speed_variation=0.5, speed_change_length_m=2.0)
    base.update(kw)
    return dataclasses.replace(sim_small_config(), **base).validate()


# -- the fields --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kw, field, shown",
    [
        ({"speed_range": [0.3]}, "sim.speed_range", "[0.3]"),
        ({"speed_range": [0.3, 0.1]}, "sim.speed_range", "[0.3, 0.1]"),
        ({"speed_range": [0.0, 0.2]}, "sim.speed_range", "[0.0, 0.2]"),
        ({"speed_range": [0.1, 0.2, 0.3]}, "sim.speed_range", "[0.1, 0.2, 0.3]"),
        ({"speed_range": ["slow", 0.2]}, "sim.speed_range[0]", "'slow'"),
        ({"speed_variation": 0.8}, "sim.speed_variation", "0.8"),
        ({"speed_variation": -0.1}, "sim.speed_variation", "-0.1"),
        ({"speed_change_length_m": 0.0}, "sim.speed_change_length_m", "0.0"),
        ({"speed_change_length_m": float("inf")}, "sim.speed_change_length_m", "inf"),
    ],
)
def test_bad_speed_fields_are_config_errors_naming_the_field(kw, field, shown):
    with pytest.raises(ConfigError) as e:
        dataclasses.replace(SimConfig(), **kw).validate()
    assert str(e.value).startswith(field) and shown in str(e.value), str(e.value)


def test_data_sim_overrides_name_the_data_sim_key():
    with pytest.raises(ConfigError, match=r"^data\.sim\.speed_variation=0\.9"):
        sim_config({"preset": "small", "sim": {"speed_variation": 0.9}}).validate("data.sim")
    with pytest.raises(ConfigError, match=r"^data\.sim\.speed_range\[1\]=True: expected a number"):
        sim_config({"preset": "small", "sim": {"speed_range": [0.1, True]}})
    cfg = sim_config({"preset": "small", "sim": {"speed_range": [0.1, 0.4], "speed_variation": 0}}).validate("data.sim")
    assert not cfg.constant_speed() and drive_profile(cfg, 0).constant  # a range alone: constant within each run


def test_a_constant_speed_config_is_described_as_before_the_fields_existed():
    """The default's run.yaml and cache key hold no speed-change field; a range or a variation shows all three."""
    assert not set(SPEED_FIELDS) & set(SimConfig().to_dict())
    assert SimConfig().constant_speed() and sim_small_config().constant_speed()
    for kw in ({"speed_range": [0.1, 0.3]}, {"speed_variation": 0.1}):
        cfg = dataclasses.replace(SimConfig(), **kw)
        assert not cfg.constant_speed() and set(SPEED_FIELDS) <= set(cfg.to_dict())
        assert SimConfig.from_dict(cfg.to_dict()) == cfg


def test_the_thesis_experiment_and_the_default_data_drive_at_a_constant_0_2():
    for overrides in ([], ["experiment=thesis"]):
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
            cfg = compose(config_name="train", overrides=overrides)
        sim = sim_config(OmegaConf.to_container(cfg.data, resolve=True))
        assert sim == SimConfig() and sim.speed == 0.2 and sim.constant_speed()
        for k in range(sim.n_runs):
            p = drive_profile(sim, k)
            assert p.constant and p.base_speed == 0.2


def test_the_speed_preset_is_sized_like_the_default_and_shrinks():
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_speed", "+data.sim.frames_per_run=3"])
    data = OmegaConf.to_container(cfg.data, resolve=True)
    assert data["preset"] == "speed"
    full = sim_config({"preset": "speed"}).validate()
    assert full == sim_speed_config() and 1200 <= full.n_runs * full.frames_per_run <= 1400
    small = sim_config(data).validate("data.sim")
    assert small.frames_per_run == 3 and small.speed_range == [0.1, 0.5] and small.speed_variation > 0
    bases = np.array([drive_profile(full, k).base_speed for k in range(full.n_runs)])
    assert np.all((bases >= 0.1) & (bases <= 0.5)) and np.ptp(bases) > 0.15  # the runs spread over the range


# -- the draw per run and the change within it ---------------------------------------------------------------
def test_each_run_draws_its_base_speed_from_its_own_stream():
    cfg = varying()
    p = [drive_profile(cfg, k) for k in range(6)]
    assert len({q.base_speed for q in p}) == 6 and all(0.15 <= q.base_speed <= 0.35 for q in p)
    assert drive_profile(cfg, 3) == p[3]  # reproducible
    assert drive_profile(dataclasses.replace(cfg, seed=1), 3).base_speed != p[3].base_speed
    # neither knob moves the other's draw: the base speed without a variation, the phases without a range
    assert drive_profile(dataclasses.replace(cfg, speed_variation=0.0), 3).base_speed == p[3].base_speed
    assert drive_profile(dataclasses.replace(cfg, speed_range=[]), 3).phases == p[3].phases
    # the range scales the same uniform draw: base = lo + (hi - lo) u
    u = (p[3].base_speed - 0.15) / 0.2
    assert drive_profile(dataclasses.replace(cfg, speed_range=[0.1, 0.5]), 3).base_speed == pytest.approx(0.1 + 0.4 * u)


def test_the_speed_changes_smoothly_within_base_times_one_plus_minus_a():
    p = SpeedProfile(2.0, 0.5, 0.3, variation=0.4, wavelength_m=3.0, phases=(0.3, 2.0, 4.1))
    t = 1e-3 * np.arange(200_000)
    v = p.speed(t)
    cruise = t >= 2.5
    assert np.all(v[t <= 2.0] == 0)
    assert v[cruise].min() >= 0.3 * 0.6 - 1e-12 and v[cruise].max() <= 0.3 * 1.4 + 1e-12
    assert np.ptp(v[cruise]) > 0.3 * 0.4  # it does change, by more than the amplitude
    # smooth: the acceleration is bounded by the ramp's and the sinusoids' (|dv/dt| <= pi b / 2T + a b * sum 2 pi b / (L c) / 3)
    acc = np.diff(v) / 1e-3
    bound = np.pi * 0.3 / (2 * 0.5) * 1.4 + 0.4 * 0.3 * np.mean(
        [2 * np.pi * 0.3 / (3.0 * c) for c in (1.0, 0.618, 0.382)]
    )
    assert np.abs(acc).max() <= bound
    # the change at 10 s of driving (3 m at the base speed, one longest wavelength): each component's phase
    # has advanced by 2 pi / c_k
    g = np.mean([np.sin(2 * np.pi / c + ph) for c, ph in zip((1.0, 0.618, 0.382), (0.3, 2.0, 4.1))])
    assert p.change(np.array([12.0]))[0] == pytest.approx(g, abs=1e-12)
    assert p.speed(np.array([12.0]))[0] == pytest.approx(0.3 * (1 + 0.4 * g), abs=1e-12)
    assert p.change(np.array([2.0]))[0] == pytest.approx(np.mean(np.sin([0.3, 2.0, 4.1])), abs=1e-12)


def test_the_integrated_drive_with_no_change_equals_the_closed_forms():
    """The general path (trapezoidal travel on the 1 kHz grid, inverted by interpolation) at a = 0 against
    :func:`travel` / :func:`time_at_travel`: within the trapezoid's error on the ramp (< 1 um, < 10 us)."""
    t = 1e-3 * np.arange(60_000)
    for speed in (0.1, 0.2, 0.5):
        v = SpeedProfile(2.0, 0.5, speed, variation=0.0).speed(t)
        np.testing.assert_array_equal(v, speed_profile(t, 2.0, 0.5, speed))
        z = travel_on_grid(t, v)
        np.testing.assert_allclose(z, travel(t, 2.0, 0.5, speed), rtol=0, atol=1e-6)
        zq = np.array([1e-3, 0.02, 0.5 * speed * 0.5, 1.0, 3.7, 0.9 * z[-1]])
        np.testing.assert_allclose(
            time_at_travel_on_grid(zq, t, z), time_at_travel(zq, 2.0, 0.5, speed), rtol=0, atol=1e-5
        )
    assert np.isnan(time_at_travel_on_grid([z[-1] + 1.0], t, z)[0])  # beyond the grid: unknown


def test_run_motion_keeps_the_closed_forms_for_a_constant_speed_and_integrates_a_varying_one():
    robot = RobotGeometry()
    cfg = dataclasses.replace(sim_small_config(), frames_per_run=4)
    world = TerrainWorld(cfg, 0, -1.0, 8.0)
    t, z, v, _, zf, tf = run_motion(cfg, world, robot)
    np.testing.assert_array_equal(z, travel(t, cfg.rest_duration, cfg.accel_duration, cfg.speed))
    np.testing.assert_array_equal(tf, time_at_travel(zf, cfg.rest_duration, cfg.accel_duration, cfg.speed))
    cfg = varying(frames_per_run=4)
    world = TerrainWorld(cfg, 0, -1.0, 8.0)
    t, z, v, _, zf, tf = run_motion(cfg, world, robot)
    p = drive_profile(cfg, 0)
    np.testing.assert_array_equal(v, p.speed(t))
    np.testing.assert_allclose(np.gradient(z, t)[1:-1], v[1:-1], rtol=0, atol=1e-5)  # z is the integral of v
    np.testing.assert_allclose(np.interp(tf, t, z), zf, rtol=0, atol=1e-9)  # frames where the travel reaches them
    assert z[-1] >= zf[-1] + cfg.end_margin - 1e-9 and t.size % 10 == 0  # whole IMU periods, past the last window


# -- a simulated run whose speed changes within its windows ---------------------------------------------------
@pytest.fixture(scope="module")
def varying_run(tmp_path_factory):
    from tcp.data.rosbag.writer import write_rosbag2
    from tcp.data.runlog import read_runlog
    from tcp.experiment import build_stages
    from tcp.sim import simulate_run

    d = tmp_path_factory.mktemp("speed")
    path = simulate_run(varying(), 0, d / "runs")
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_small"])
    folder = read_runlog(path)
    return {
        "dir": d,
        "path": path,
        "folder": folder,
        "bag": write_rosbag2(folder, d / "bag"),
        "stages": build_stages(cfg),
        "pairing": OmegaConf.to_container(cfg.pairing),
    }


@pytest.mark.slow
def test_the_run_records_its_drawn_speed_and_its_true_trajectory(varying_run):
    from tcp.data.truth import read_trajectory

    meta = yaml.safe_load((varying_run["path"] / "run.yaml").read_text())["simulator"]
    cfg = SimConfig.from_dict(meta["config"])
    assert cfg == varying()
    p = drive_profile(cfg, 0)
    assert meta["speed"] == {"base_speed": p.base_speed, "phases": list(p.phases)}
    tr = read_trajectory(varying_run["path"] / "truth")
    np.testing.assert_allclose(tr["speed"], p.speed(tr["t"]), rtol=1e-8, atol=1e-12)
    # the written travel is the integral of the written speed (trapezoid on the 100 Hz samples)
    dz = travel_on_grid(tr["t"], tr["speed"]) - (tr["z"] - tr["z"][0])
    assert np.abs(dz).max() < 1e-4


@pytest.mark.slow
def test_window_speed_from_odometry_is_the_true_mean_speed_within_half_a_percent(varying_run):
    """Issue 17: on windows whose true speed varies by at least 10 % (from truth/trajectory.csv), the samples'
    speed (odometry: window length over crossing time) is the true travel over [t_lo, t_hi] over its duration
    within 0.5 %."""
    from tcp.data.perframe import process_run
    from tcp.data.pairing import motion_window
    from tcp.data.truth import read_trajectory

    run = varying_run["folder"]
    out = process_run(run, varying_run["stages"], varying_run["pairing"], workers=1, progress=False)
    assert out["speed"].size >= 8 and np.all(np.isfinite(out["speed"]))
    # the window's times: when the origin's odometry distance reaches its ends (as the pairing finds them)
    lo, hi = motion_window(out["s"], Z_NEAR, Z_FAR, run.robot.wheelbase, varying_run["pairing"]["window"])
    s_strict = run.odom_s + np.arange(run.odom_s.size) * 1e-12
    t_lo, t_hi = np.interp(lo, s_strict, run.odom_t), np.interp(hi, s_strict, run.odom_t)
    tr = read_trajectory(run.root / "truth")
    true_mean = (np.interp(t_hi, tr["t"], tr["z"]) - np.interp(t_lo, tr["t"], tr["z"])) / (t_hi - t_lo)
    spread = np.array(
        [np.ptp(tr["speed"][(tr["t"] >= a) & (tr["t"] <= b)]) / m for a, b, m in zip(t_lo, t_hi, true_mean)]
    )
    varies = spread >= 0.10
    assert varies.sum() >= 4, spread
    rel = np.abs(out["speed"] / true_mean - 1.0)
    assert rel[varies].max() < 0.005, rel[varies]
    assert rel.max() < 0.005, rel
    # the speeds differ from window to window: the test is not of one constant
    assert np.ptp(true_mean) / true_mean.mean() > 0.2


@pytest.mark.slow
def test_a_bag_of_the_run_gives_the_same_finite_window_speeds(varying_run, tmp_path):
    from tcp.data.perframe import process_run
    from tcp.data.rosbag.reader import read_rosbag

    stages, pairing = varying_run["stages"], varying_run["pairing"]
    a = process_run(varying_run["folder"], stages, pairing, workers=1, progress=False)
    b = process_run(
        read_rosbag(varying_run["bag"], {"cache_dir": str(tmp_path / "cache")}),
        stages,
        pairing,
        workers=1,
        progress=False,
    )
    np.testing.assert_array_equal(b["frame_id"], a["frame_id"])
    assert a["speed"].size >= 8 and np.all(np.isfinite(b["speed"]))
    np.testing.assert_allclose(b["speed"], a["speed"], rtol=1e-5)
    assert np.ptp(a["speed"]) / np.mean(a["speed"]) > 0.2  # a varying speed, read back window by window


@pytest.mark.slow
def test_the_speed_preset_shrunk_simulates_through_the_data_source():
    """``data=sim_speed`` with a few frames, through the data source and its cache: two runs at their own base
    speeds, each within the preset's range, their true speeds within base * (1 +- a) once the ramp is over."""
    from tcp.data.sources import resolve_runs
    from tcp.data.truth import read_trajectory

    data = {"source": "sim", "preset": "speed", "sim": {"n_runs": 2, "frames_per_run": 3}}
    runs = resolve_runs(data, progress=False)
    assert [p.name for p in runs] == ["run_000", "run_001"]
    cfg = sim_config(data)
    bases = []
    for k, path in enumerate(runs):
        meta = yaml.safe_load((path / "run.yaml").read_text())["simulator"]
        base = meta["speed"]["base_speed"]
        assert base == drive_profile(cfg, k).base_speed and 0.1 <= base <= 0.5
        tr = read_trajectory(path / "truth")
        cruise = tr["t"] > cfg.rest_duration + cfg.accel_duration
        v = tr["speed"][cruise]
        assert v.min() >= base * (1 - cfg.speed_variation) - 1e-9 and v.max() <= base * (1 + cfg.speed_variation) + 1e-9
        bases.append(base)
    assert bases[0] != bases[1]
