"""The simulated world's variety (issue 3): every thesis terrain type, procedural textures that repeat
seamlessly, lighting drawn per run within its configured range, and the data-set statistics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tcp.core.errors import ConfigError
from tcp.sim import SimConfig
from tcp.sim.looks import TERRAIN_LOOKS
from tcp.sim.render import PROCEDURAL, plank_texture, tile_texture
from tcp.sim.stats import at_rest_imu, class_balance, terrain_vibration
from tcp.sim.terrain import TerrainWorld, draw_lighting

THESIS_TYPES = {"gravel", "stones", "grass", "woodchip", "asphalt", "granulated_asphalt", "tiles", "wood"}


def test_default_world_has_every_thesis_terrain_type():
    cfg = SimConfig()
    assert THESIS_TYPES <= set(cfg.terrain_types) <= set(TERRAIN_LOOKS)
    # uniform terrains differ in micro-roughness: no two types share (rms height, Hurst exponent)
    pairs = list(zip(cfg.terrain_rms_height, cfg.terrain_hurst))
    assert len(set(pairs)) == len(pairs)


@pytest.mark.parametrize("make", [tile_texture, plank_texture])
def test_procedural_textures_repeat_without_a_seam(make):
    img = make()
    assert img.dtype == np.float32 and img.shape == (512, 512)
    assert abs(float(img.mean()) - 1.0) < 0.15 and img.min() > 0
    # across the wrap (last column -> first column, last row -> first row) the texture steps no more than
    # at its largest step inside the image (a grout line or a board gap): tiling shows no new seam
    for axis in (1, 0):
        steps = np.abs(np.diff(img, axis=axis)).mean(axis=1 - axis)
        wrap = np.abs(np.take(img, 0, axis=axis) - np.take(img, -1, axis=axis)).mean()
        assert wrap <= 1.05 * steps.max()
    # and a texture that is not periodic fails that check: the test can tell
    ramp = img + np.linspace(0, 1, img.shape[1], dtype=np.float32)[None, :]
    steps = np.abs(np.diff(ramp, axis=1)).mean(axis=0)
    assert np.abs(ramp[:, 0] - ramp[:, -1]).mean() > 1.05 * steps.max()


def test_tiles_have_dark_grout_on_the_tile_grid():
    img = tile_texture(n=512, tiles=2)
    rows = img.mean(axis=1)
    # grout lines at the tile edges (rows 0 and 256), tiles in between: the grout is clearly darker
    assert rows[256] < 0.8 * rows[128] and rows[0] < 0.8 * rows[128]
    assert set(PROCEDURAL) == {"tiles", "planks"}


def test_lighting_is_drawn_per_run_within_the_range_and_reproducibly():
    cfg = SimConfig()
    L = [draw_lighting(cfg, [cfg.seed, k]) for k in range(8)]
    el = np.array([x["sun_elevation_deg"] for x in L])
    az = np.array([x["sun_azimuth_deg"] for x in L])
    ex = np.array([x["exposure"] for x in L])
    assert np.all((el >= cfg.sun_elevation_min_deg) & (el <= cfg.sun_elevation_max_deg))
    assert np.all((az >= cfg.sun_azimuth_min_deg) & (az <= cfg.sun_azimuth_max_deg))
    assert np.all(np.abs(ex / cfg.exposure - 1) <= cfg.exposure_jitter + 1e-12)
    assert len(set(el.round(6))) == 8, "runs must differ in lighting"
    assert draw_lighting(cfg, [cfg.seed, 3]) == L[3]
    fixed = dataclasses.replace(cfg, sun_elevation_min_deg=30.0, sun_elevation_max_deg=30.0, exposure_jitter=0.0)
    lf = draw_lighting(fixed, [0, 5])
    assert lf["sun_elevation_deg"] == 30.0 and lf["exposure"] == cfg.exposure
    world = TerrainWorld(fixed, 5, -1.0, 3.0)
    assert world.lighting == lf


def test_lighting_range_errors_name_the_key():
    with pytest.raises(ConfigError, match="sun_elevation_max_deg"):
        SimConfig(sun_elevation_min_deg=40.0, sun_elevation_max_deg=30.0).validate()
    with pytest.raises(ConfigError, match="sun_azimuth_max_deg"):
        SimConfig(sun_azimuth_min_deg=10.0, sun_azimuth_max_deg=0.0).validate()
    with pytest.raises(ConfigError, match="exposure_jitter"):
        SimConfig(exposure_jitter=1.5).validate()


# -- statistics --------------------------------------------------------------------------------------
class _Samples:
    def __init__(self, **kw):
        self.__dict__.update(kw)

    def __len__(self):
        return len(self.y)


def test_terrain_vibration_medians_on_a_hand_made_table():
    s = _Samples(
        y=np.array([0.1, 0.3, 0.2, 1.0, 2.0, 0.5, 0.7]),
        truth_terrain=np.array(["a", "a", "a", "a", "b", "b", "b"], dtype=object),
        truth_artifact=np.array([0, 0, 0, 1, 1, 0, 0], bool),
    )
    rows = {r["terrain"]: r for r in terrain_vibration(s)}
    assert rows["a"]["n_free"] == 3 and rows["a"]["p2p_free_g"] == pytest.approx(0.2)
    assert rows["a"]["n_artifact"] == 1 and rows["a"]["p2p_artifact_g"] == pytest.approx(1.0)
    assert rows["b"]["p2p_free_g"] == pytest.approx(0.6) and rows["b"]["p2p_artifact_g"] == pytest.approx(2.0)


def test_at_rest_imu_uses_only_the_samples_before_the_wheels_turn():
    t = np.arange(0, 4, 0.01)
    az = np.where(t < 2.0, 1.03, 5.0) + 0.0
    odom_t = np.arange(0, 4, 0.05)
    odom_s = np.clip(odom_t - 2.0, 0, None) * 0.2
    run = _Samples(imu_t=t, imu_az=az, odom_t=odom_t, odom_s=odom_s)
    r = at_rest_imu(run)
    assert r["mean_g"] == pytest.approx(1.03) and r["std_g"] == pytest.approx(0.0, abs=1e-12)
    assert 195 <= r["n"] <= 206


def test_class_balance_matches_a_direct_count_and_falls_with_the_gate():
    from tcp.data.samples import Samples
    from tcp.stages.tnud import ContrastDistanceTnud

    rng = np.random.default_rng(0)
    n = 200
    top = np.sort(rng.uniform(0, 1, (n // 2, 2, 40)).astype(np.float32), axis=2)[:, :, ::-1]
    top = np.repeat(top, 2, axis=0)
    pixels = np.full((n, 2), 1500)
    s = Samples(
        X=np.zeros((n, 1)),
        y=np.zeros(n),
        run=np.full(n, "r", object),
        frame_id=np.repeat(np.arange(n // 2), 2),
        side=np.tile([0, 1], n // 2),
        s=np.zeros(n),
        top_cd=top,
        roi_pixels=pixels,
        truth_artifact=np.zeros(n, bool),
        truth_terrain=np.full(n, "", object),
        has_truth=False,
        feature_names=["x"],
    )
    stage = ContrastDistanceTnud(cd_gate=0.5)
    gates = [0.3, 0.35, 0.4, 0.5, 0.9]
    bal = class_balance(s, stage, gates)
    f = [bal[g] for g in gates]
    assert all(a >= b for a, b in zip(f, f[1:]))
    assert f[0] > f[-1]
    # the oracle (SPEC §3, scope=frame): a frame is non-uniform when its pixels above the gate, over both
    # ROIs, exceed pixel_gate x the two ROIs' pixels
    for g in gates:
        count = (top > g).sum(axis=(1, 2))
        direct = count > stage.pixel_gate * pixels.sum(axis=1)
        assert bal[g] == pytest.approx(direct.mean())
    assert bal[0.5] == pytest.approx(s.labels(stage).mean())


def test_footprint_overlaps_equals_the_brute_force_over_every_artifact():
    from tcp.data.truth import _rect_distance, footprint_overlaps

    rng = np.random.default_rng(1)
    n = 300
    root = rng.random(n) < 0.3
    art = {
        "x": rng.uniform(-1, 1, n),
        "z": rng.uniform(0, 20, n),
        "radius": rng.uniform(0.03, 0.1, n),
        "length": np.where(root, rng.uniform(0.3, 0.9, n), 0.0),
        "angle": rng.uniform(-0.6, 0.6, n),
    }
    z0 = np.arange(0, 10, 0.5) + 0.44
    x0, x1, z1 = np.full(z0.size, 0.15), np.full(z0.size, 0.25), z0 + 0.25
    got = footprint_overlaps(art, x0, x1, z0, z1)
    s = np.linspace(-0.5, 0.5, 65)
    px = art["x"][:, None] + (art["length"] * np.cos(art["angle"]))[:, None] * s
    pz = art["z"][:, None] + (art["length"] * np.sin(art["angle"]))[:, None] * s
    d = _rect_distance(
        px[None], pz[None], x0[:, None, None], x1[:, None, None], z0[:, None, None], z1[:, None, None]
    ).min(axis=2)
    want = d < art["radius"][None, :]
    np.testing.assert_array_equal(got, want)
    assert want.any() and (~want).any()


def test_terrain_vibration_counts_only_clear_windows_as_free():
    s = _Samples(
        y=np.array([0.1, 0.9, 0.2, 1.0]),
        truth_terrain=np.array(["a"] * 4, dtype=object),
        truth_artifact=np.array([0, 0, 0, 1], bool),
    )
    assert terrain_vibration(s)[0]["p2p_free_g"] == pytest.approx(0.2)
    r = terrain_vibration(s, clear=np.array([1, 0, 1, 0], bool))[0]
    assert r["n_free"] == 2 and r["p2p_free_g"] == pytest.approx(0.15) and r["n_artifact"] == 1


def test_clear_windows_see_a_stone_under_either_wheel_outside_the_roi(tmp_path):
    from tcp.core.io import write_csv
    from tcp.robot.geometry import RobotGeometry
    from tcp.sim.stats import clear_windows

    robot = RobotGeometry()
    td = tmp_path / "truth"
    td.mkdir()
    # frame 0 at z=0: a stone in the right track 0.1 m past the ROI's far edge (inside the wheelbase span);
    # frame 1 at z=5: nothing near
    write_csv(
        td / "artifacts.csv",
        {
            "id": np.array([0]),
            "kind": np.array(["stone"], object),
            "x": np.array([0.2]),
            "z": np.array([0.789]),
            "radius": np.array([0.02]),
            "height": np.array([0.05]),
            "length": np.array([0.0]),
            "angle": np.array([0.0]),
        },
        float_format="%.6f",
    )
    write_csv(
        td / "terrain.csv",
        {"z_start": np.array([-10.0]), "z_end": np.array([100.0]), "type": np.array(["gravel"], object)},
        float_format="%.6f",
    )
    write_csv(
        td / "frames.csv",
        {
            "frame_id": np.array([0, 1]),
            "t": np.array([0.0, 1.0]),
            "z_true": np.array([0.0, 5.0]),
            "x_true": np.zeros(2),
            "heave": np.zeros(2),
            "pitch": np.zeros(2),
            "roll": np.zeros(2),
        },
        float_format="%.9g",
    )
    run = _Samples(root=tmp_path, robot=robot)
    assert clear_windows(run, [0, 1], 0.439, 0.689).tolist() == [False, True]
    assert robot.wheelbase / 2 > 0.1  # the stone lies within the half wheelbase past the ROI
