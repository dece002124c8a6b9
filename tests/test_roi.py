"""Wheel-track ROIs: ground interval, projected corners, perspective patches (SPEC §1, §4)."""

import dataclasses

import numpy as np
import pytest

from tcp.camera import THESIS_C, THESIS_K, THESIS_R, thesis_calibration
from tcp.errors import ConfigError, FrameError
from tcp.geometry import RobotGeometry
from tcp.stages import StageSpec
from tcp.stages.roi import RoiPatches, WheelTrackRoi, WheelTrackRoiConfig, stage_specs

K, R, C = np.array(THESIS_K), np.array(THESIS_R), np.array(THESIS_C)


def hand_project(x, z):
    """p ~ K R^T (P - C) for the ground point (x, 0, z) (SPEC §1: eq. 4.2 read as the camera pose)."""
    p = K @ (R.T @ (np.array([x, 0.0, z]) - C))
    return p[:2] / p[2]


def hand_blind_zone():
    """Forward distance where the ray through the centre of the bottom row, (959.5, 1079), meets y = 0."""
    d = R @ np.linalg.solve(K, [959.5, 1079.0, 1.0])
    s = -C[1] / d[1]
    return C[2] + s * d[2]


@pytest.fixture(scope="module")
def setup():
    return WheelTrackRoi(), thesis_calibration(), RobotGeometry()


def test_ground_interval(setup):
    roi, cal, _ = setup
    bz = hand_blind_zone()
    assert bz == pytest.approx(0.419, abs=1e-3)
    z_near, z_far = roi.ground_interval(cal)
    assert z_near == pytest.approx(bz + 0.02, abs=1e-12) and z_far == pytest.approx(bz + 0.27, abs=1e-12)
    assert (round(z_near, 3), round(z_far, 3)) == (0.439, 0.689)
    assert WheelTrackRoi(margin=0.05, length=0.3).ground_interval(cal) == pytest.approx((bz + 0.05, bz + 0.35))


def test_polygons_against_hand_projection(setup):
    roi, cal, robot = setup
    z_near, z_far = hand_blind_zone() + 0.02, hand_blind_zone() + 0.27
    # eq. 3.10: inner edge at L/2 = 0.15, outer at L/2 + W_r = 0.25; left (x < 0) first
    expected = np.array(
        [
            [hand_project(x, z) for x, z in [(-0.25, z_near), (-0.15, z_near), (-0.15, z_far), (-0.25, z_far)]],
            [hand_project(x, z) for x, z in [(0.15, z_near), (0.25, z_near), (0.25, z_far), (0.15, z_far)]],
        ]
    )
    got = roi.polygons(cal, robot)
    assert got.shape == (2, 4, 2) and got.dtype == np.float64
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
    # SPEC §1: the left ROI spans about u = 455-666 at its near edge (v ~ 1045) and u = 586-744 at its far
    # edge (v ~ 718); the near edge here is at z = 0.439 (the SPEC's check point is 0.438, v = 1045.1)
    left = got[0]
    np.testing.assert_allclose(left[[0, 1], 0], [455, 666], atol=1.5)
    np.testing.assert_allclose(left[[3, 2], 0], [586, 744], atol=1.5)
    np.testing.assert_allclose(left[[0, 1], 1], 1045, atol=2)
    np.testing.assert_allclose(left[[2, 3], 1], 718, atol=1.5)
    # the SPEC's check point on the right track's outer edge
    np.testing.assert_allclose(cal.project([[0.15, 0, 0.438]])[0], [1295.9, 1045.1], atol=0.1)
    # symmetric about the principal point's column: u_left + u_right = 2 c_x at each mirrored corner
    np.testing.assert_allclose(got[0, [0, 1, 2, 3], 0] + got[1, [1, 0, 3, 2], 0], 2 * K[0, 2], atol=1e-9)


def test_patch_shape_and_dtype(setup):
    roi, cal, robot = setup
    img = np.random.default_rng(0).integers(0, 256, (1080, 1920, 3), dtype=np.uint8)
    out = roi.extract(img, cal, robot)
    assert isinstance(out, RoiPatches)
    assert out.patches.shape == (2, 250, 100) and out.patches.dtype == np.uint8
    np.testing.assert_array_equal(out.polygons, roi.polygons(cal, robot))
    rgb = WheelTrackRoi(colour=True).extract(img, cal, robot).patches
    assert rgb.shape == (2, 250, 100, 3) and rgb.dtype == np.uint8
    assert WheelTrackRoi(resolution=0.002).extract(img, cal, robot).patches.shape == (2, 125, 50)


def render_ground(cal, texture):
    """Image whose pixel (u, v) shows texture(x, z) of the ground point its ray meets (inverse mapping)."""
    v, u = np.mgrid[600:1080, 300:1700]
    P = cal.ground_point(np.column_stack([u.ravel(), v.ravel()]).astype(np.float64))
    img = np.zeros((cal.height, cal.width, 3), np.uint8)
    img[600:1080, 300:1700] = texture(P[:, 0], P[:, 2]).reshape(v.shape + (3,))
    return img


def patch_centres(roi, robot, cal, side):
    """Ground (x, z) of every patch pixel centre: x = x_min + (c + 0.5) res, z = z_far - (r + 0.5) res."""
    z_near, z_far = roi.ground_interval(cal)
    x_min = -(robot.track_inner_half + robot.wheel_width) if side == 0 else robot.track_inner_half
    r, c = np.mgrid[0:250, 0:100]
    return x_min + (c + 0.5) * 0.001, z_far - (r + 0.5) * 0.001


def test_warp_of_a_known_ground_texture(setup):
    roi, cal, robot = setup
    sq = 0.02  # checker squares of 20 mm

    def checker(x, z):
        on = (np.floor(x / sq) + np.floor(z / sq)) % 2 == 1
        return np.repeat(np.where(on, 255, 0).astype(np.uint8)[:, None], 3, axis=1)

    patches = roi.extract(render_ground(cal, checker), cal, robot).patches
    for side in (0, 1):
        x, z = patch_centres(roi, robot, cal, side)
        expected = (np.floor(x / sq) + np.floor(z / sq)) % 2 == 1
        # away from the squares' edges (1.5 mm: bilinear blur of about one image pixel = 0.5-0.7 mm)
        d = lambda t: np.abs(t / sq - np.round(t / sq)) * sq  # noqa: E731
        clear = (d(x) > 0.0015) & (d(z) > 0.0015)
        assert clear.mean() > 0.7
        np.testing.assert_array_equal(patches[side][clear] > 127, expected[clear])
        # a mirrored or flipped patch would not match
        assert np.mean((patches[side][:, ::-1] > 127)[clear] == expected[clear]) < 0.9
        assert np.mean((patches[side][::-1] > 127)[clear] == expected[clear]) < 0.9


def test_warp_orientation_and_metric_scale(setup):
    _, cal, robot = setup
    roi = WheelTrackRoi(colour=True)
    z_near, _ = roi.ground_interval(cal)

    def red(x):  # 2.5 levels per mm across each track (|x| from 0.15 to 0.25 m)
        return (np.abs(x) - 0.15) / 0.1 * 250

    def green(z):  # a sawtooth, 2.5 levels per mm along z, restarting every 100 mm
        return ((z - z_near) % 0.1) / 0.1 * 250

    def texture(x, z):
        return np.column_stack([red(x), green(z), np.full_like(x, 128)]).round().clip(0, 255).astype(np.uint8)

    img = render_ground(cal, texture)
    patches = roi.extract(img, cal, robot).patches.astype(np.float64)
    for side in (0, 1):
        x, z = patch_centres(roi, robot, cal, side)
        smooth = np.abs(((z - z_near) / 0.1 + 0.5) % 1 - 0.5) > 0.02  # 2 mm from the sawtooth's jumps
        err_r, err_g = patches[side][..., 0] - red(x), patches[side][..., 1] - green(z)
        assert np.abs(err_r).max() <= 1.5 and np.abs(err_g[smooth]).max() <= 1.5
        # The patch grid tiles the rectangle, centres half a pixel in. Putting the rectangle's corners on
        # the corner pixels' centres instead stretches the patch: the error would drift linearly from
        # +1.25 to -1.25 levels across it. Fit the drift of the column (row) mean errors.
        drift_r = np.polyfit(np.arange(100), err_r.mean(axis=0), 1)[0] * 100
        rows = np.flatnonzero(smooth.all(axis=1))
        drift_g = np.polyfit(rows, err_g[rows].mean(axis=1), 1)[0] * 250
        assert abs(drift_r) < 0.5 and abs(drift_g) < 0.5, (drift_r, drift_g)
        assert abs(err_r.mean()) < 0.2 and abs(err_g[rows].mean()) < 0.2
    # far edge on top, x to the right: red falls across the left track and rises across the right one
    assert patches[0, :, 0, 0].mean() > 245 and patches[0, :, -1, 0].mean() < 5
    assert patches[1, :, 0, 0].mean() < 5 and patches[1, :, -1, 0].mean() > 245
    assert patches[0, 0, :, 1].mean() == pytest.approx(green(z_near + 0.2495), abs=1)  # top row: far edge
    # gray: OpenCV luminance of the RGB patch
    gray = WheelTrackRoi().extract(img, cal, robot).patches.astype(np.float64)
    np.testing.assert_allclose(gray, patches @ [0.299, 0.587, 0.114], atol=1.0)


def test_roi_outside_image_raises(setup):
    roi, cal, robot = setup
    img = np.zeros((1080, 1920, 3), np.uint8)
    # far edge beyond the top row's ground distance (3.33 m)
    with pytest.raises(FrameError, match="roi_outside_image") as e:
        WheelTrackRoi(margin=3.0).extract(img, cal, robot)
    assert e.value.reason == "roi_outside_image" and e.value.frame_id is None
    # a platform wider than the field of view
    wide = RobotGeometry(track_inner_half=0.6)
    with pytest.raises(FrameError, match=r"roi_outside_image.*left ROI corner 0"):
        roi.extract(img, cal, wide)


def test_bad_input(setup):
    roi, cal, robot = setup
    with pytest.raises(ValueError, match=r"RGB uint8 array of shape \(H, W, 3\).*float32"):
        roi.extract(np.zeros((1080, 1920, 3), np.float32), cal, robot)
    with pytest.raises(ValueError, match=r"image is 960 x 540 pixels but the calibration is for 1920 x 1080"):
        roi.extract(np.zeros((540, 960, 3), np.uint8), cal, robot)
    with pytest.raises(ConfigError, match=r"roi.length must be > 0"):
        WheelTrackRoi(length=0)
    with pytest.raises(ConfigError, match=r"roi.resolution must be in \(0, roi.length\]"):
        WheelTrackRoi(resolution=1.0)


def test_config_and_specs():
    cfg = WheelTrackRoiConfig()
    assert cfg._target_ == "tcp.stages.roi.WheelTrackRoi"
    stage = WheelTrackRoi(**{k: v for k, v in dataclasses.asdict(cfg).items() if k != "_target_"})
    assert (stage.margin, stage.length, stage.resolution, stage.colour) == (0.02, 0.25, 0.001, False)
    (spec,) = stage_specs()
    assert isinstance(spec, StageSpec) and (spec.kind, spec.name, spec.config) == ("roi", "wheel_tracks", WheelTrackRoiConfig)
