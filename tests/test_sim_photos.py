"""Terrain types that take their look from the user's photos (sim.terrain_texture_files): the texture made
of a photo, the seam of its tiling, the cache key of its content, the errors of a bad file, the options of
tcp simulate and data.sim, and the statistics a simulated run's ROI patches carry."""

from __future__ import annotations

import dataclasses
import shutil

import cv2
import numpy as np
import pytest

from tcp.core.errors import ConfigError
from tcp.robot.geometry import RobotGeometry
from tcp.sim import SimConfig, simulate_dataset
from tcp.sim.config import PHOTO_FIELDS, SPEED_FIELDS
from tcp.sim.photos import MAX_PHOTO_SIDE, MIN_PHOTO_SIDE, mirror_tile, photo_texture, read_photo, seam_step
from tcp.sim.render import _photo
from tcp.sim.source import SIM, key_config, sim_cache_key, sim_config


def write_png(path, img):
    assert cv2.imwrite(str(path), np.ascontiguousarray(img)), path
    return str(path)


def noise_photo(n=256, mean=128.0, std=38.0, sigma=4.0, seed=0, colour=False):
    """A smooth random texture (Gaussian-blurred white noise, ``sigma`` pixels) of the given mean and
    standard deviation (8-bit grey, or the same grey in three channels)."""
    rng = np.random.default_rng(seed)
    g = cv2.GaussianBlur(rng.standard_normal((n, n)).astype(np.float32), (0, 0), sigma)
    g = mean + std * (g - g.mean()) / g.std()
    img = np.clip(np.round(g), 0, 255).astype(np.uint8)
    return np.dstack([img] * 3) if colour else img


def one_type(**kw):
    """A world of one terrain type (granulated asphalt: contrast 0.7), without artifacts or sensor noise,
    frames as PNG (no JPEG loss): what the frame holds is the photo, the tint and the light."""
    base = dict(
        n_runs=1,
        frames_per_run=4,
        terrain_types=["granulated_asphalt"],
        terrain_rms_height=[0.0015],
        terrain_hurst=[0.6],
        terrain_artifact_scale=[0.0],
        terrain_root_fraction=[0.0],
        sensor_noise=0.0,
        image_format="png",
    )
    base.update(kw)
    return SimConfig(**base)


# -- the texture -------------------------------------------------------------------------------------
def test_photo_texture_is_the_built_in_conversion_mirrored():
    rgb = np.dstack([noise_photo(64, seed=s) for s in (1, 2, 3)])
    tex = photo_texture(rgb)
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    np.testing.assert_allclose(tex[:64, :64], grey / grey.mean(), rtol=1e-6)  # texture_image: grey, mean 1
    np.testing.assert_array_equal(tex[:64, 64:], tex[:64, :64][:, ::-1])
    np.testing.assert_array_equal(tex[64:], tex[:64][::-1])
    assert tex.shape == (128, 128) and abs(float(tex.mean()) - 1.0) < 1e-5
    # the built-in photos go through the same conversion (texture_image) and are unchanged by it
    import skimage.data

    g = skimage.data.grass()
    g = (cv2.cvtColor(g, cv2.COLOR_RGB2GRAY) if g.ndim == 3 else g).astype(np.float32)
    np.testing.assert_allclose(_photo("grass", False), g / g.mean(), rtol=1e-6)


def test_large_photo_is_shrunk_keeping_its_aspect():
    tex = photo_texture(np.full((600, 3000, 3), 90, np.uint8))
    assert tex.shape == (2 * 205, 2 * MAX_PHOTO_SIDE)  # 600 * 1024 / 3000 = 204.8 -> 205 rows
    np.testing.assert_allclose(tex, 1.0)


def test_mirror_tiling_has_no_seam_and_wrapping_the_photo_has_one():
    """The mean absolute step across the border of the repeated tile vs inside it: the mirrored tile's
    border joins each edge to itself (step 0); the photo wrapped as it is (a ramp plus fine noise)
    jumps from one edge to the other, far above its inside step (the measure can fail)."""
    rng = np.random.default_rng(4)
    ramp = np.linspace(40, 200, 96)[None, :] + np.linspace(0, 30, 80)[:, None]
    img = np.clip(ramp + rng.normal(0, 3, (80, 96)), 0, 255).astype(np.uint8)
    border, inside = seam_step(photo_texture(img))
    assert border <= inside and border < 1e-6
    border_w, inside_w = seam_step(img.astype(np.float64) / img.mean())
    assert border_w > 10 * inside_w
    assert mirror_tile(img).shape == (160, 192)


# -- errors ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("case", ["missing", "corrupt", "small", "black"])
def test_a_bad_photo_is_a_config_error_naming_type_and_file_before_any_frame(tmp_path, case):
    path = tmp_path / f"{case}.png"
    if case == "corrupt":
        path.write_bytes(b"\x89PNG\r\n\x1a\n this is not really an image")
    elif case == "small":
        write_png(path, noise_photo(MIN_PHOTO_SIDE)[:, : MIN_PHOTO_SIDE - 1])
    elif case == "black":
        write_png(path, np.zeros((40, 40), np.uint8))
    expected = {
        "missing": "does not exist",
        "corrupt": "not a readable image",
        "small": "at least 32 pixels",
        "black": "is black",
    }[case]
    cfg = one_type(terrain_texture_files=[str(path)])
    with pytest.raises(ConfigError, match=expected) as e:
        cfg.validate()
    assert "sim.terrain_texture_files[0] (granulated_asphalt)" in str(e.value) and str(path) in str(e.value)
    out = tmp_path / "out"
    with pytest.raises(ConfigError):
        simulate_dataset(cfg, out, progress=False, workers=1)
    assert not out.exists() or not any(p.suffix in (".png", ".jpg") for p in out.rglob("*"))
    # through data=sim_*: the data.sim key is named
    with pytest.raises(ConfigError, match=r"data\.sim\.terrain_texture_files\[1\] \(grass\)"):
        SIM.check({"preset": "small", "sim": {"terrain_texture_files": [None, str(path)] + [None] * 6}})


def test_photo_lists_are_checked_against_the_types(tmp_path):
    ok = write_png(tmp_path / "ok.png", noise_photo(64))
    with pytest.raises(ConfigError, match=r"terrain_texture_files: expected \[\] or 1 values"):
        one_type(terrain_texture_files=[ok, None]).validate()
    for bad in (0.0, float("inf"), float("nan")):
        with pytest.raises(ConfigError, match=r"terrain_texture_scale_m\[0\] \(granulated_asphalt\): must be a finite"):
            one_type(terrain_texture_files=[ok], terrain_texture_scale_m=[bad]).validate()
    with pytest.raises(ConfigError, match="has no photo"):
        one_type(terrain_texture_scale_m=[0.5]).validate()
    with pytest.raises(ConfigError, match=r"data\.sim\.terrain_texture_files\[0\]=3: expected a string or null"):
        sim_config({"preset": "small", "sim": {"terrain_texture_files": [3] + [None] * 7}})
    cfg = sim_config(
        {
            "preset": "small",
            "sim": {
                "terrain_texture_files": [None, ok] + [None] * 6,
                "terrain_texture_scale_m": [None, 1] + [None] * 6,
            },
        }
    ).validate()
    assert cfg.terrain_texture_scale_m[1] == 1.0 and isinstance(cfg.terrain_texture_scale_m[1], float)
    assert cfg.texture_scale(1) == 1.0 and cfg.texture_scale(0) == 0.35  # null: the look's scale (gravel)


def test_hydra_override_reaches_data_sim(tmp_path):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from tcp.core import plugins
    from tcp.cli import conf_dir

    ok = write_png(tmp_path / "ok.png", noise_photo(64))
    files = "[" + ",".join(["null", ok] + ["null"] * 6) + "]"
    plugins.register_stages(conf_dir())  # the schema's config groups
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(
            config_name="train",
            overrides=[
                "data=sim_small",
                f"+data.sim.terrain_texture_files={files}",
                "+data.sim.terrain_texture_scale_m=[null,0.8,null,null,null,null,null,null]",
            ],
        )
    data = OmegaConf.to_container(cfg.data, resolve=True)
    SIM.check(data)
    sc = sim_config(data)
    assert sc.terrain_texture_files[1] == ok and sc.texture_scale(1) == 0.8 and sc.has_photos()


# -- the cache key -----------------------------------------------------------------------------------
def test_cache_key_follows_the_photo_content_not_its_name(tmp_path):
    a = write_png(tmp_path / "a.png", noise_photo(64, seed=1))
    cfg = one_type(terrain_texture_files=[a])
    key = sim_cache_key(cfg)
    b = tmp_path / "sub" / "renamed.png"
    b.parent.mkdir()
    shutil.move(a, b)
    assert sim_cache_key(dataclasses.replace(cfg, terrain_texture_files=[str(b)])) == key  # renamed: same key
    write_png(b, noise_photo(64, seed=2))  # edited in place
    assert sim_cache_key(dataclasses.replace(cfg, terrain_texture_files=[str(b)])) != key
    assert sim_cache_key(one_type()) != key  # no photo: the built-in look
    assert sim_cache_key(
        dataclasses.replace(cfg, terrain_texture_files=[str(b)], terrain_texture_scale_m=[0.9])
    ) != sim_cache_key(dataclasses.replace(cfg, terrain_texture_files=[str(b)]))


def test_no_photo_keeps_the_config_part_of_the_key():
    """Null everywhere is no photo at all: the key's config holds exactly the fields it held before the
    photo fields (and the speed-change fields, :data:`SPEED_FIELDS`, at a constant speed) existed, so a
    default world's key differs only by the simulator's code hash."""
    base = SimConfig()
    before = {k: v for k, v in dataclasses.asdict(base).items() if k not in PHOTO_FIELDS + SPEED_FIELDS}
    assert key_config(base) == before and base.to_dict() == before
    nulls = dataclasses.replace(base, terrain_texture_files=[None] * 8, terrain_texture_scale_m=[None] * 8)
    assert key_config(nulls) == before and sim_cache_key(nulls) == sim_cache_key(base)


# -- simulated runs ----------------------------------------------------------------------------------
def _roi_linear(run_dir):
    """Linear radiance (sRGB decoded) of every frame's two ROI patches, colour: (frames, 2, h, w, 3)."""
    from tcp.data.runlog import read_runlog
    from tcp.stages.roi import WheelTrackRoi

    run = read_runlog(run_dir)
    roi = WheelTrackRoi(colour=True)
    out = []
    for i in range(run.frame_id.size):
        p = roi.extract(run.load_image(i), run.calibration, RobotGeometry()).patches.astype(np.float64) / 255.0
        out.append(np.where(p <= 0.04045, p / 12.92, ((p + 0.055) / 1.055) ** 2.4))
    return np.stack(out)


@pytest.mark.slow
def test_roi_patches_carry_the_photos_mean_and_contrast_after_the_look(tmp_path):
    """The same world (sun, micro-roughness, macro variation) with a flat grey photo and with a textured
    one: per ROI pixel, their linear-radiance ratio is the look's ``contrast * t + 1 - contrast`` with t the
    photo normalised to mean 1, so its mean is 1 (the tint times the light is the ground's mean, whatever
    the photo's own mean) and its std is contrast (0.7) x the photo's coefficient of variation (0.30).
    Tolerances: the 8 patches (0.2 m^2) sample a texture of 8 mm correlation length in ~500 independent
    spots, so the sample mean and std of t are within ~1 % and ~3 % (one sigma); bilinear resampling
    (texture, frame, ROI warp) and 8-bit quantisation take a few % more of the std. Mean: +-0.03,
    contrast: +-10 % relative."""
    from tcp.sim.looks import TERRAIN_LOOKS

    flat = write_png(tmp_path / "flat.png", np.full((64, 64), 77, np.uint8))
    photo = noise_photo(256, mean=150.0, std=45.0, sigma=4.0, seed=3, colour=True)  # cv 0.30
    textured = write_png(tmp_path / "textured.jpg", photo)  # a JPEG: OpenCV decodes it, its loss is in t
    t = photo_texture(cv2.cvtColor(cv2.imread(textured), cv2.COLOR_BGR2RGB))
    cv = float(t.std())  # the photo as decoded, normalised to mean 1
    assert 0.27 < cv < 0.33
    runs = {}
    for name, f in (("flat", flat), ("textured", textured)):
        cfg = one_type(terrain_texture_files=[f], terrain_texture_scale_m=[0.5])
        runs[name] = _roi_linear(simulate_dataset(cfg, tmp_path / name, progress=False, workers=1)[0])
    ratio = runs["textured"] / runs["flat"]
    c = TERRAIN_LOOKS["granulated_asphalt"].contrast
    assert abs(float(ratio.mean()) - 1.0) < 0.03
    assert float(ratio.std()) == pytest.approx(c * cv, rel=0.10)
    # the look's tint: the flat world's channels stand as the tint's (neutral grey here) and the light is on
    tint = np.array(TERRAIN_LOOKS["granulated_asphalt"].tint)
    mean_rgb = runs["flat"].mean(axis=(0, 1, 2, 3))
    np.testing.assert_allclose(mean_rgb / mean_rgb.sum(), tint / tint.sum(), atol=0.01)
    assert runs["flat"].std() > 0.01 * runs["flat"].mean()  # the sun on the micro-roughness still shades it


@pytest.mark.slow
def test_photo_world_keeps_artifacts_and_records_the_photo(tmp_path):
    """With artifacts on, a photo world still has them (the truth lists stones in view) and its run.yaml
    records the photo's path and content digest."""
    import yaml

    from tcp.core.cachekey import file_digest

    f = write_png(tmp_path / "p.png", noise_photo(128, seed=5))
    cfg = one_type(terrain_texture_files=[f], terrain_artifact_scale=[1.0], frames_per_run=2)
    run = simulate_dataset(cfg, tmp_path / "out", progress=False, workers=1)[0]
    meta = yaml.safe_load((run / "run.yaml").read_text())["simulator"]
    assert meta["config"]["terrain_texture_files"] == [f]
    assert meta["texture_files_sha256"] == [file_digest(f)]
    assert len((run / "truth" / "artifacts.csv").read_text().splitlines()) > 1
    assert read_photo(f, "x").shape == (128, 128, 3)


def test_cli_per_type_options():
    from tcp.cli.simulate import _per_type

    types = ["gravel", "grass"]
    assert _per_type(["grass=a.png"], types, "--texture", str) == [None, "a.png"]
    assert _per_type(["gravel=0.5"], types, "--texture-scale", float) == [0.5, None]
    for bad, msg in (
        (["sand=a.png"], "unknown terrain type 'sand'"),
        (["grass"], "expected TYPE=VALUE"),
        (["grass=a", "grass=b"], "given twice"),
    ):
        with pytest.raises(ConfigError, match=msg):
            _per_type(bad, types, "--texture", str)
    with pytest.raises(ConfigError, match="is not a float"):
        _per_type(["grass=big"], types, "--texture-scale", float)
