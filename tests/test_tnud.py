"""TNUD: contrast-distance kernels, the refined map, the ROI rasteriser and the stages (SPEC §3)."""

import dataclasses
import math

import cv2
import numpy as np
import pytest
from skimage.draw import polygon2mask

from tcp.core.errors import ConfigError
from tcp.robot.camera import thesis_calibration
from tcp.robot.color import srgb_to_lightness
from tcp.robot.geometry import RobotGeometry
from tcp.stages import StageSpec
from tcp.stages.contrast import (
    block_contrast,
    contrast_distance_map,
    fuse_cd_levels,
    global_contrast,
    lightness_pyramid,
    refined_cd_map,
    rgb_lightness_pyramid,
)
from tcp.stages.roi import WheelTrackRoi
from tcp.stages.tnud import (
    ContrastDistanceConfig,
    ContrastDistanceTnud,
    NoTnud,
    NoTnudConfig,
    TnudResult,
    polygon_box,
    polygon_mask,
    roi_pixels,
    stage_specs,
    tnud_labels,
    top_values,
)

# -- references (loops, test only) -----------------------------------------------------------------


def loop_block_contrast(L, w, before=None, mode="reflect"):
    """Eq. 3.7 block by block: rows/cols x - w//2 .. x - w//2 + w - 1, reflect-101 (numpy 'reflect')."""
    before = w // 2 if before is None else before
    after = w - before - 1
    P = np.pad(L, ((before, after), (before, after)), mode=mode)
    out = np.empty(L.shape)
    for i in range(L.shape[0]):
        for j in range(L.shape[1]):
            B = P[i : i + w, j : j + w]
            out[i, j] = np.std(B) / max(np.mean(B), 1.0)  # population std (ddof=0)
    return out


def loop_cd_map(L, w):
    gc = np.std(L) / max(np.mean(L), 1.0)
    return np.abs(gc - loop_block_contrast(L, w))


def loop_refined(L, w, scales):
    H, W = L.shape
    maps = []
    for s in scales:
        size = (round(W * s), round(H * s))
        level = L if size == (W, H) else cv2.resize(L, size, interpolation=cv2.INTER_AREA)
        cd = loop_cd_map(level, w)
        maps.append(cd if size == (W, H) else cv2.resize(cd, (W, H), interpolation=cv2.INTER_LINEAR))
    return np.max(maps, axis=0)


@pytest.fixture(scope="module")
def offset_image():
    rng = np.random.default_rng(3)
    L = 80.0 + rng.normal(0, 0.5, (40, 50))
    L[10:18, 30:41] += 6.0  # a brighter patch: the map has structure, not only noise
    L[25:, :4] = 0.4  # a dark corner: block means below 1 use max(MEAN, 1)
    return L


# -- kernels ---------------------------------------------------------------------------------------


def test_global_contrast_known():
    assert global_contrast(np.array([[40.0, 60.0]])) == pytest.approx(0.2, abs=1e-15)
    assert global_contrast(np.array([[0.0, 0.5]])) == pytest.approx(0.25, abs=1e-15)  # max(mean, 1)
    L = np.random.default_rng(0).uniform(0, 100, (31, 17))
    assert global_contrast(L) == pytest.approx(np.std(L) / np.mean(L), rel=1e-12)
    assert global_contrast(L.astype(np.float32)) == pytest.approx(np.std(L) / np.mean(L), rel=1e-6)


@pytest.mark.parametrize("w", [16, 5, 2])
def test_cd_map_against_loop(offset_image, w):
    ref = loop_cd_map(offset_image, w)
    got = contrast_distance_map(offset_image, w)
    assert got.dtype == np.float64 and got.shape == offset_image.shape
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    # border pixels (reflect-101 and the anchor are what decide them) are included above; check they
    # would fail with the other common conventions, so the test can tell them apart
    C = block_contrast(offset_image, w)
    symmetric = loop_block_contrast(offset_image, w, mode="symmetric")  # reflect (cba|abc) instead of 101
    assert np.abs(symmetric - C)[0].min() > 1e-7  # the whole first row differs
    np.testing.assert_allclose(symmetric[w:-w, w:-w], C[w:-w, w:-w], rtol=0, atol=1e-9)
    if w % 2 == 0:  # for even w the anchor matters: x - w/2 + 1 .. x + w/2 is another block
        other = loop_block_contrast(offset_image, w, before=w // 2 - 1)
        assert np.abs(other - C).max() > 1e-4


def test_block_contrast_cancellation():
    # 80 +- 1e-5: naive float64 E[L^2] - E[L]^2 loses about 6400 * 1e-16 * w^2 ~ 1e-11 of a 1e-10 variance
    rng = np.random.default_rng(5)
    L = 80.0 + rng.normal(0, 1e-5, (24, 30))
    ref = loop_block_contrast(L, 8)
    got = block_contrast(L, 8)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=0)
    # the naive formula misses this tolerance, so the test does check the cancellation
    k = dict(ddepth=-1, ksize=(8, 8), normalize=True, borderType=cv2.BORDER_REFLECT_101)
    naive = np.sqrt(np.maximum(cv2.boxFilter(L * L, **k) - cv2.boxFilter(L, **k) ** 2, 0)) / 80.0
    assert np.abs(naive - ref).max() > 1e-6 * ref.max()
    # a constant block has exactly zero contrast (the variance is clamped at 0, never NaN)
    assert np.all(block_contrast(np.full((20, 20), 37.25), 16) == 0.0)


def test_refined_map_against_loop():
    rng = np.random.default_rng(7)
    L = cv2.resize(rng.uniform(20, 90, (8, 10)), (80, 64), interpolation=cv2.INTER_CUBIC)
    L += rng.normal(0, 2, L.shape)
    scales = (1.0, 0.5, 0.25)
    ref = loop_refined(L, 4, scales)
    got = refined_cd_map(L, 4, scales)
    assert got.dtype == np.float32 and got.shape == L.shape
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-6)  # float32 map and float32 resize weights
    # the max really takes more than one scale
    single = loop_cd_map(L, 4)
    assert np.count_nonzero(ref > single + 1e-3) > 20


@pytest.mark.parametrize("scales", [(1.0, 0.5, 0.25), (0.7, 0.3)])
def test_region_equals_full_map(scales):
    rng = np.random.default_rng(11)
    L = (
        cv2.resize(rng.uniform(10, 90, (12, 16)), (203, 151), interpolation=cv2.INTER_CUBIC)
        + rng.normal(0, 3, (151, 203))
    ).astype(np.float32)
    full = refined_cd_map(L, 8, scales)
    for box in [(0, 0, 203, 151), (0, 0, 40, 30), (150, 100, 203, 151), (61, 37, 62, 38), (17, 80, 190, 97)]:
        x0, y0, x1, y1 = box
        part = refined_cd_map(L, 8, scales, region=box)
        assert part.shape == (y1 - y0, x1 - x0)
        np.testing.assert_allclose(part, full[y0:y1, x0:x1], rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match=r"region must be \(x0, y0, x1, y1\)"):
        refined_cd_map(L, 8, scales, region=(0, 0, 300, 10))


def test_region_equals_full_map_exactly_for_integer_factors():
    # 1080p-like proportions: levels 1/2 and 1/4 divide the image, so a region's upscaled map is
    # cv2.resize of a crop by the same factor -- bit for bit the whole-image map's values
    rng = np.random.default_rng(12)
    H, W = 216, 384
    L = (
        cv2.resize(rng.uniform(10, 90, (9, 16)), (W, H), interpolation=cv2.INTER_CUBIC) + rng.normal(0, 3, (H, W))
    ).astype(np.float32)
    levels = lightness_pyramid(L)
    full = fuse_cd_levels(levels, (H, W), 16)
    per_level_full = [fuse_cd_levels([lv], (H, W), 16) for lv in levels]
    for box in [(0, 0, 40, 30), (W - 37, H - 29, W, H), (101, 57, 263, 171), (5, 0, 6, 216), (0, 100, 384, 101)]:
        x0, y0, x1, y1 = box
        np.testing.assert_array_equal(fuse_cd_levels(levels, (H, W), 16, box), full[y0:y1, x0:x1])
        for lv, ref in zip(levels, per_level_full):
            np.testing.assert_array_equal(fuse_cd_levels([lv], (H, W), 16, box), ref[y0:y1, x0:x1])
    # the upscaling really is OpenCV's INTER_LINEAR of the whole level's CD map
    cd = contrast_distance_map(levels[2], 16).astype(np.float32)
    np.testing.assert_allclose(
        per_level_full[2], cv2.resize(cd, (W, H), interpolation=cv2.INTER_LINEAR), rtol=0, atol=1e-6
    )


def test_pyramid_levels_are_area_averages_of_the_full_plane():
    # the 1/4 level is made from the 1/2 level: still the 4 x 4 area average of the full plane
    rng = np.random.default_rng(13)
    L = rng.uniform(0, 100, (120, 200)).astype(np.float32)
    lab = lightness_pyramid(L, (1.0, 0.5, 0.25))
    direct = cv2.resize(L, (50, 30), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(lab[2], direct, rtol=2e-6, atol=0)
    np.testing.assert_allclose(lab[2], L.astype(np.float64).reshape(30, 4, 50, 4).mean(axis=(1, 3)), rtol=2e-6)
    np.testing.assert_allclose(lab[1], L.astype(np.float64).reshape(60, 2, 100, 2).mean(axis=(1, 3)), rtol=2e-6)
    # order and non-dividing scales do not matter: each level is still the area average of the plane
    for scales in [(0.25, 0.5, 1.0), (1.0, 0.3, 0.25)]:
        for s, level in zip(scales, lightness_pyramid(L, scales)):
            size = (round(200 * s), round(120 * s))
            np.testing.assert_allclose(level, cv2.resize(L, size, interpolation=cv2.INTER_AREA), rtol=2e-6, atol=1e-5)


def test_pyramids():
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, (60, 84, 3), dtype=np.uint8)
    L = srgb_to_lightness(img)
    lab = lightness_pyramid(L, (1.0, 0.5, 0.25))
    rgb = rgb_lightness_pyramid(img, (1.0, 0.5, 0.25))
    assert [x.shape for x in lab] == [(60, 84), (30, 42), (15, 21)] == [x.shape for x in rgb]
    assert lab[0] is L
    np.testing.assert_array_equal(rgb[0], L)
    # an area average of 2 x 2 L* values, against resizing RGB first (a different, thesis order)
    np.testing.assert_allclose(lab[1][3, 5], L[6:8, 10:12].mean(), rtol=1e-6)
    assert np.abs(lab[1] - rgb[1]).max() > 0.1
    np.testing.assert_array_equal(fuse_cd_levels(lab, L.shape, 8), refined_cd_map(L, 8))


# -- rasteriser ------------------------------------------------------------------------------------


def test_polygon_mask_against_skimage():
    rng = np.random.default_rng(4)
    for _ in range(30):
        c = rng.uniform(5, 55, 2)
        ang = np.sort(rng.uniform(0, 2 * np.pi, 4))
        rad = rng.uniform(3, 25, 4)
        poly = np.column_stack([c[0] + rad * np.cos(ang), c[1] + rad * np.sin(ang)])  # star-shaped
        e = np.roll(poly, -1, axis=0) - poly
        turns = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
        if np.any(turns < 0):  # angles sorted, so the polygon is counter-clockwise (in x right, y down)
            with pytest.raises(ValueError, match="convex"):
                polygon_mask(poly, (0, 0, 60, 60))
            continue
        ref = polygon2mask((60, 60), poly[:, ::-1])  # skimage: (row, col), pixel centres at integers
        for p in (poly, poly[::-1]):  # either orientation
            box = polygon_box(p, (60, 60))
            full = np.zeros((60, 60), bool)
            full[box[1] : box[3], box[0] : box[2]] = polygon_mask(p, box)
            np.testing.assert_array_equal(full, ref)
        assert roi_pixels(poly[None], (60, 60))[0] == ref.sum()


def test_polygon_mask_boundary_and_clipping():
    # the centres on the boundary count: a square with corners on pixel centres has (n + 1)^2 pixels
    sq = np.array([[2.0, 3.0], [6.0, 3.0], [6.0, 7.0], [2.0, 7.0]])
    assert roi_pixels(sq[None], (20, 20))[0] == 25
    assert roi_pixels(sq[None] + 0.5, (20, 20))[0] == 16
    # parts outside the image have no pixels; a polygon wholly outside has none
    assert roi_pixels((sq - 4.0)[None], (20, 20))[0] == 3 * 4
    assert roi_pixels((sq + 100.0)[None], (20, 20))[0] == 0


def test_top_values():
    np.testing.assert_array_equal(top_values([0.2, 0.9, 0.5], 2), np.float32([0.9, 0.5]))
    np.testing.assert_array_equal(top_values([], 2), np.float32([-np.inf, -np.inf]))


# -- stages ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scene():
    """A 1080p terrain-like image with stones in both wheel tracks, and the thesis ROIs."""
    rng = np.random.default_rng(0)
    base = cv2.resize(rng.random((54, 96)).astype(np.float32), (1920, 1080), interpolation=cv2.INTER_CUBIC)
    g = 110 + 40 * base + rng.normal(0, 6, (1080, 1920))
    for u, v, r, val in [(560, 900, 25, 30), (620, 780, 12, 230), (1350, 850, 18, 20)]:
        cv2.circle(g, (u, v), r, val, -1)
    g = np.clip(g, 0, 255)
    img = np.dstack([g, 0.9 * g, 0.8 * g]).astype(np.uint8)
    polys = WheelTrackRoi().polygons(thesis_calibration(), RobotGeometry())
    return img, polys


@pytest.fixture(scope="module")
def full_result(scene):
    img, polys = scene
    return ContrastDistanceTnud(keep_map=True)(img, polys)


def test_stage_result_shapes(scene, full_result):
    img, polys = scene
    res = ContrastDistanceTnud()(img, polys)
    assert isinstance(res, TnudResult) and res.cd_map is None
    n = res.roi_pixels
    assert res.roi_pixels.dtype == np.int64 and n.shape == (2,)
    np.testing.assert_array_equal(n, roi_pixels(polys, img.shape[:2]))
    assert 55_000 < n[0] < 65_000  # about 211..158 px wide over 326 rows
    k = math.floor(0.05 * n.sum()) + 1
    assert res.top_cd.shape == (2, k) and res.top_cd.dtype == np.float32
    assert np.all(np.diff(res.top_cd, axis=1) <= 0)
    assert full_result.cd_map.shape == (1080, 1920) and full_result.cd_map.dtype == np.float32
    # deterministic
    np.testing.assert_array_equal(ContrastDistanceTnud()(img, polys).top_cd, res.top_cd)


def test_roi_only_equals_full_image(scene, full_result):
    img, polys = scene
    fast = ContrastDistanceTnud(roi_only=True)(img, polys)
    slow = ContrastDistanceTnud(roi_only=False)(img, polys)
    np.testing.assert_array_equal(fast.roi_pixels, slow.roi_pixels)
    np.testing.assert_allclose(fast.top_cd, slow.top_cd, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(slow.top_cd, full_result.top_cd)
    # the same inside the ROI masks, pixel by pixel
    for p in polys:
        box = polygon_box(p, (1080, 1920))
        mask = polygon_mask(p, box)
        part = fuse_cd_levels(lightness_pyramid(srgb_to_lightness(img)), (1080, 1920), 16, box)
        x0, y0, x1, y1 = box
        np.testing.assert_allclose(part[mask], full_result.cd_map[y0:y1, x0:x1][mask], rtol=0, atol=1e-5)


@pytest.mark.parametrize("scope", ["frame", "roi"])
def test_sweep_labels_equal_direct_count(scene, full_result, scope):
    img, polys = scene
    cd_map = full_result.cd_map
    masks = [polygon2mask(cd_map.shape, p[:, ::-1]) for p in polys]  # an independent rasteriser
    n = np.array([m.sum() for m in masks])
    np.testing.assert_array_equal(n, full_result.roi_pixels)
    seen = set()
    for cd_gate in (0.35, 0.4, 0.45, 0.5):
        counts = np.array([np.count_nonzero(cd_map[m] > cd_gate) for m in masks])
        for pixel_gate in (0.005, 0.01, 0.03, 0.05):
            if scope == "frame":
                direct = np.repeat(counts.sum() > pixel_gate * n.sum(), 2)
            else:
                direct = counts > pixel_gate * n
            got = tnud_labels(full_result.top_cd[None], full_result.roi_pixels[None], cd_gate, pixel_gate, scope)[0]
            np.testing.assert_array_equal(got, direct, err_msg=f"cd_gate={cd_gate} pixel_gate={pixel_gate}")
            stage = ContrastDistanceTnud(cd_gate=cd_gate, pixel_gate=pixel_gate, scope=scope)
            np.testing.assert_array_equal(stage.label(full_result), direct)
            seen.add(tuple(direct))
    assert len(seen) >= 2  # the sweep crosses the decision, so the comparison means something


def test_stage_mask_cache_follows_the_polygons(scene):
    # the stage keeps the ROI masks of recent polygons; other polygons (another calibration) get their own
    img, polys = scene
    stage = ContrastDistanceTnud()
    moved = polys + np.array([37.25, -21.5])
    first, second, again = stage(img, polys), stage(img, moved), stage(img, polys)
    np.testing.assert_array_equal(second.top_cd, ContrastDistanceTnud()(img, moved).top_cd)
    np.testing.assert_array_equal(second.roi_pixels, roi_pixels(moved, img.shape[:2]))
    np.testing.assert_array_equal(again.top_cd, first.top_cd)
    assert not np.array_equal(first.top_cd, second.top_cd)
    for _ in range(20):  # bounded
        stage(img, moved + np.random.default_rng(_).uniform(-5, 5, (2, 4, 2)))
    assert len(stage._mask_cache) <= 8


def test_tnud_detection_precision_recall_per_gate():
    # SPEC §8: precision and recall of TNUD's labels against the simulator's artifacts, per CD gate,
    # from the stored top values (tcp.experiment logs these with every run)
    from tcp.data.samples import Samples
    from tcp.experiment import tnud_detection

    # four frames, two samples each (left, right); 100 pixels per ROI, pixel gate 0.01 -> more than 2
    # pixels of the two ROIs together (scope=frame) must exceed the CD gate
    frame_top = np.array(
        [
            [[0.9, 0.8, 0.7, 0.1], [0.2, 0.1, 0.0, 0.0]],  # 3 above 0.6: non-uniform up to cd_gate < 0.7
            [[0.45, 0.45, 0.1, 0.0], [0.45, 0.0, 0.0, 0.0]],  # 3 above 0.4, none above 0.45
            [[0.3, 0.2, 0.1, 0.0], [0.3, 0.2, 0.1, 0.0]],  # uniform at every gate below
            [[0.6, 0.55, 0.5, 0.5], [0.0, 0.0, 0.0, 0.0]],  # 4 above 0.45, 2 above 0.5
        ],
        np.float32,
    )
    truth_frames = np.array([True, False, False, True])
    n = 8
    samples = Samples(
        X=np.zeros((n, 1)),
        y=np.zeros(n),
        run=np.array(["r"] * n, dtype=object),
        frame_id=np.repeat(np.arange(4), 2),
        side=np.tile([0, 1], 4),
        s=np.zeros(n),
        top_cd=np.repeat(frame_top, 2, axis=0),
        roi_pixels=np.full((n, 2), 100),
        truth_artifact=np.repeat(truth_frames, 2),
        truth_terrain=np.array(["gravel"] * n, dtype=object),
        has_truth=True,
        feature_names=["x"],
    )
    stage = ContrastDistanceTnud(cd_gate=0.5, pixel_gate=0.01, scope="frame")
    rows = {r["cd_gate"]: r for r in tnud_detection(samples, stage, [0.35, 0.45, 0.5, 0.75])}
    # predicted non-uniform frames: 0.35 -> {0, 1, 3}; 0.45 -> {0, 3}; 0.5 -> {0}; 0.75 -> {}
    assert rows[0.35]["precision"] == pytest.approx(2 / 3) and rows[0.35]["recall"] == 1.0
    assert rows[0.45]["precision"] == 1.0 and rows[0.45]["recall"] == 1.0
    assert rows[0.5]["precision"] == 1.0 and rows[0.5]["recall"] == 0.5
    assert math.isnan(rows[0.75]["precision"]) and rows[0.75]["recall"] == 0.0
    assert rows[0.35]["non_uniform_fraction"] == 0.75
    assert tnud_detection(samples, NoTnud(), [0.5]) == []


def test_tnud_labels_refuses_inexact_gates():
    # K = 3 per ROI. Frame scope with need = 5 > K: left has 10 pixels above the gate in truth but only 3
    # are stored, so the stored sum (3) could not tell; the call must refuse rather than say "uniform".
    top = np.array([[[0.9, 0.9, 0.9], [-np.inf] * 3]], np.float32)
    pix = np.array([[100, 100]])
    assert tnud_labels(top, pix, 0.5, 0.01, "frame")[0].tolist() == [True, True]  # need 3 <= K: exact
    with pytest.raises(ValueError, match="raise tnud.max_pixel_gate"):
        tnud_labels(top, pix, 0.5, 0.02, "frame")
    with pytest.raises(ValueError, match="raise tnud.max_pixel_gate"):
        tnud_labels(top, pix, 0.5, 0.03, "roi")
    with pytest.raises(ValueError, match=r"scope must be one of \['frame', 'roi'\]"):
        tnud_labels(top, pix, 0.5, 0.01, "image")


def test_rgb_pyramid_space_differs_slightly(scene, full_result):
    img, polys = scene
    res = ContrastDistanceTnud(pyramid_space="rgb")(img, polys)
    np.testing.assert_array_equal(res.roi_pixels, full_result.roi_pixels)
    diff = np.abs(res.top_cd - full_result.top_cd)
    assert 0 < diff.max() < 0.05


def test_config_and_validation():
    cfg = ContrastDistanceConfig()
    assert cfg.scales == [1.0, 0.5, 0.25] and cfg.scales is not ContrastDistanceConfig().scales
    kwargs = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "_target_"}
    stage = ContrastDistanceTnud(**kwargs)
    assert stage.enabled and (stage.cd_gate, stage.pixel_gate, stage.scope) == (0.5, 0.01, "frame")
    with pytest.raises(ConfigError, match=r"scope must be one of \['frame', 'roi'\], got 'image'"):
        ContrastDistanceTnud(scope="image")
    with pytest.raises(ValueError, match=r"pyramid_space must be one of \['lab', 'rgb'\]"):
        ContrastDistanceTnud(pyramid_space="xyz")
    with pytest.raises(ValueError, match=r"pixel_gate must be in \[0, tnud.max_pixel_gate = 0.05\]"):
        ContrastDistanceTnud(pixel_gate=0.1)
    with pytest.raises(ValueError, match=r"cd_gate must be a finite number >= 0"):
        ContrastDistanceTnud(cd_gate=-1)
    with pytest.raises(ValueError, match=r"scales must be a non-empty sequence of numbers in \(0, 1\]"):
        ContrastDistanceTnud(scales=[1.0, 2.0])
    with pytest.raises(ValueError, match=r"block must be an integer >= 2"):
        ContrastDistanceTnud(block=1)


def test_bad_input(scene):
    img, polys = scene
    stage = ContrastDistanceTnud()
    with pytest.raises(ValueError, match=r"image must be uint8 RGB, got dtype float64"):
        stage(img.astype(np.float64), polys)
    with pytest.raises(ValueError, match=r"image must be an RGB array of shape \(H, W, 3\)"):
        stage(img[..., 0], polys)
    with pytest.raises(ValueError, match=r"polygons must have shape \(2, 4, 2\)"):
        stage(img, polys[0])
    with pytest.raises(ValueError, match=r"L must be float32 or float64"):
        block_contrast(np.zeros((8, 8), np.uint8))
    with pytest.raises(ValueError, match=r"non-empty 2-D lightness plane"):
        global_contrast(np.zeros((2, 8, 8)))


def test_no_tnud(scene, full_result):
    img, polys = scene
    stage = NoTnud()
    res = stage(img, polys)
    assert not stage.enabled
    assert res.top_cd.shape == (2, 1) and np.all(res.top_cd == -np.inf)
    np.testing.assert_array_equal(res.roi_pixels, full_result.roi_pixels)
    assert stage.label(res).tolist() == [False, False]
    assert tnud_labels(res.top_cd[None], res.roi_pixels[None], 0.0, 0.0)[0].tolist() == [False, False]
    with pytest.raises(ValueError, match=r"polygons must have shape"):
        stage(img, polys[:1])


def test_stage_specs():
    specs = stage_specs()
    assert [(s.kind, s.name) for s in specs] == [("tnud", "contrast_distance"), ("tnud", "none")]
    assert all(isinstance(s, StageSpec) for s in specs)
    assert specs[0].config is ContrastDistanceConfig and specs[1].config is NoTnudConfig
    assert NoTnudConfig()._target_ == "tcp.stages.tnud.NoTnud"
    assert ContrastDistanceConfig()._target_ == "tcp.stages.tnud.ContrastDistanceTnud"
