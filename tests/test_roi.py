"""Wheel-track ROIs: ground interval, projected corners, perspective patches (SPEC §1, §4)."""

import dataclasses

import numpy as np
import pytest

from tcp.core.errors import ConfigError, FrameError
from tcp.robot.camera import THESIS_C, THESIS_K, THESIS_R, thesis_calibration
from tcp.robot.geometry import RobotGeometry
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
    assert isinstance(spec, StageSpec) and (spec.kind, spec.name, spec.config) == (
        "roi",
        "wheel_tracks",
        WheelTrackRoiConfig,
    )


# ---- lens distortion (issue 3 B): undistorted patches, distorted-image polygons -------------------
DIST = np.array([-0.12, 0.05, 0.0008, -0.0006, -0.01])  # plumb_bob k1, k2, p1, p2, k3: mild barrel


def orthonormal(cal):
    """The thesis camera with its R made exactly orthonormal (the thesis prints it to 4 digits, R^T R = I to
    1e-4), so that OpenCV's Rodrigues round trip and ray/projection round trips are exact."""
    a = np.arctan2(cal.R[1, 2], cal.R[1, 1])
    R = np.array([[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])
    return dataclasses.replace(cal, R=R)


def distorted(cal, dist=DIST):
    return dataclasses.replace(orthonormal(cal), distortion=np.asarray(dist, float))


def smooth_texture(x, z):
    """A smooth RGB ground texture (periods 30-50 mm, i.e. 40+ image pixels: bilinear resampling is exact to ~1 level)."""
    r = 127 + 100 * np.sin(2 * np.pi * x / 0.03) * np.cos(2 * np.pi * z / 0.04)
    g = 127 + 100 * np.cos(2 * np.pi * (x + z) / 0.05)
    return np.column_stack([r, g, np.full_like(x, 60.0)]).round().clip(0, 255).astype(np.uint8)


def distort_image(img, cal_d):
    """What the distorted camera sees: pixel p of the result shows the undistorted image at OpenCV's
    undistortPoints(p) (cv2.remap, bilinear). Only rows 560-1080 are filled (enough for the ROIs)."""
    import cv2

    v, u = np.mgrid[560:1080, 0:1920].astype(np.float32)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    und = cv2.undistortPoints(
        np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2), cal_d.K, cal_d.distortion, None, None, cal_d.K, crit
    )
    und = und.reshape(v.shape + (2,)).astype(np.float32)
    out = np.zeros_like(img)
    out[560:1080] = cv2.remap(img, und[..., 0], und[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    return out


def test_distorted_camera_gives_the_undistorted_patches(setup):
    """The ROI of a distorted image through the distortion-aware calibration is the ROI of the undistorted
    image through the pinhole calibration, on the same ground rectangle."""
    import cv2

    _, cal, robot = setup
    cal, cal_d = orthonormal(cal), distorted(cal)
    # barrel distortion: the bottom row sees closer ground; pick margins that put both ROIs on one interval
    bz, bz_d = cal.blind_zone(), cal_d.blind_zone()
    assert bz_d < bz - 0.004
    roi, roi_d = WheelTrackRoi(margin=0.02, colour=True), WheelTrackRoi(margin=0.02 + bz - bz_d, colour=True)
    assert roi_d.ground_interval(cal_d) == pytest.approx(roi.ground_interval(cal), abs=1e-12)

    img = render_ground(cal, smooth_texture)
    ref = roi.extract(img, cal, robot)
    got = roi_d.extract(distort_image(img, cal_d), cal_d, robot)
    err = got.patches.astype(float) - ref.patches.astype(float)
    inner = err[:, 3:-3, 3:-3]  # away from the patch borders
    assert np.abs(inner).max() <= 3 and np.abs(inner).mean() < 0.6, (np.abs(inner).max(), np.abs(inner).mean())
    # the pinhole calibration on the distorted image is visibly wrong (so the test can fail)
    wrong = roi_d.extract(distort_image(img, cal_d), dataclasses.replace(cal_d, distortion=np.zeros(0)), robot)
    assert np.abs(wrong.patches.astype(float) - ref.patches.astype(float)).mean() > 10

    # polygons: the ground corners through OpenCV's own projectPoints (world-to-camera R^T, -R^T C)
    z_near, z_far = roi_d.ground_interval(cal_d)
    corners = np.array(
        [
            [[x, 0, z] for x, z in [(a, z_near), (b, z_near), (b, z_far), (a, z_far)]]
            for a, b in [(-0.25, -0.15), (0.15, 0.25)]
        ]
    )
    rvec, _ = cv2.Rodrigues(cal.R.T)
    expected, _ = cv2.projectPoints(corners.reshape(-1, 1, 3), rvec, -cal.R.T @ cal.C, cal.K, DIST)
    np.testing.assert_allclose(got.polygons, expected.reshape(2, 4, 2), rtol=0, atol=1e-6)
    np.testing.assert_allclose(roi_d.polygons(cal_d, robot), got.polygons, rtol=0, atol=0)
    # and they differ from the pinhole corners of the same ground points by several pixels
    assert (
        np.abs(
            got.polygons
            - dataclasses.replace(cal_d, distortion=np.zeros(0)).project(corners.reshape(-1, 3)).reshape(2, 4, 2)
        ).max()
        > 5
    )


def test_distorted_blind_zone_and_rays(setup):
    _, cal, _ = setup
    cal, cal_d = orthonormal(cal), distorted(cal)
    # the bottom row's centre pixel sees the ground at the blind zone, through the distortion
    P = cal_d.ground_point([[959.5, 1079.0]])
    assert P[0, 2] == cal_d.blind_zone() and P[0, 1] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(cal_d.project(P)[0], [959.5, 1079.0], atol=1e-6)
    uv = np.array([[100.0, 1000.0], [1800.0, 700.0], [959.5, 1079.0]])
    np.testing.assert_allclose(cal_d.project(cal_d.ground_point(uv)), uv, atol=1e-6)


def test_zero_distortion_is_the_pinhole_path(setup, monkeypatch):
    """Zero coefficients change nothing: same polygons and bit-identical patches through the homography warp."""
    import cv2

    roi, cal, robot = setup
    img = np.random.default_rng(1).integers(0, 256, (1080, 1920, 3), dtype=np.uint8)
    ref = WheelTrackRoi().extract(img, cal, robot)
    assert cal.distortion.size == 0 and not cal.has_distortion
    for zeros in (np.zeros(5), np.zeros(8)):
        cal0 = dataclasses.replace(cal, distortion=zeros)
        assert not cal0.has_distortion and cal0.blind_zone() == cal.blind_zone()
        monkeypatch.setattr(cv2, "remap", None)  # the pinhole path never remaps
        out = WheelTrackRoi().extract(img, cal0, robot)
        monkeypatch.undo()
        np.testing.assert_array_equal(out.patches, ref.patches)
        np.testing.assert_array_equal(out.polygons, ref.polygons)


def test_distorted_roi_outside_image_raises(setup):
    _, cal, robot = setup
    with pytest.raises(FrameError, match="roi_outside_image"):
        WheelTrackRoi(margin=3.0).extract(np.zeros((1080, 1920, 3), np.uint8), distorted(cal), robot)
