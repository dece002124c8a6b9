"""sRGB -> L*a*b* with the thesis's constants (eq. 3.2-3.5)."""

import numpy as np
import pytest
from skimage import color as skcolor

from tcp.robot.color import D65_WHITE, cbrt_nonnegative, srgb_to_lab, srgb_to_lightness


def thesis_lightness(v):
    """L* of a gray sRGB value v in [0, 1], by hand from eq. 3.2-3.5 (R = G = B, so Y = lin * row sum)."""
    lin = v / 12.92 if v <= 0.04045 else ((v + 0.055) / 1.055) ** 2.4
    Y = lin * (0.212671 + 0.715160 + 0.072169)
    g = Y ** (1 / 3) if Y > 0.008856 else 7.787 * Y + 16 / 116
    return 116 * g - 16


@pytest.mark.parametrize("fn", [srgb_to_lightness, lambda x, dtype: srgb_to_lab(x, dtype=dtype)[..., 0]])
def test_known_lightness(fn):
    assert fn(np.array([255, 255, 255], np.uint8), dtype=np.float64) == pytest.approx(100.0, abs=1e-12)
    assert fn(np.array([0, 0, 0], np.uint8), dtype=np.float64) == pytest.approx(0.0, abs=1e-12)
    # mid gray 0.5: ((0.5 + 0.055) / 1.055)^2.4 = 0.21404, L* = 116 * 0.21404^(1/3) - 16 = 53.389
    assert fn(np.array([0.5, 0.5, 0.5]), dtype=np.float64) == pytest.approx(thesis_lightness(0.5), abs=1e-10)
    assert thesis_lightness(0.5) == pytest.approx(53.38896, abs=1e-5)
    # a dark gray on the linear branches of both eq. 3.2 and eq. 3.5: 5/255 -> L* = 903.29 * 0.0196 / 12.92
    assert fn(np.array([5, 5, 5], np.uint8), dtype=np.float64) == pytest.approx(thesis_lightness(5 / 255), abs=1e-10)
    assert thesis_lightness(5 / 255) == pytest.approx(1.37087, abs=1e-5)
    # pure red: Y = 0.212671, L* = 116 * 0.212671^(1/3) - 16
    assert fn(np.array([1.0, 0.0, 0.0]), dtype=np.float64) == pytest.approx(116 * 0.212671 ** (1 / 3) - 16, abs=1e-10)


def test_white_is_the_thesis_white():
    # eq. 3.3's rows sum to the D65 white of eq. 3.4, so sRGB white is exactly (100, 0, 0)
    np.testing.assert_allclose(srgb_to_lab(np.array([1.0, 1.0, 1.0]), dtype=np.float64), [100, 0, 0], atol=1e-12)
    np.testing.assert_allclose(D65_WHITE, [0.950456, 1.0, 1.088754])


def test_against_skimage_random():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (64, 80, 3), dtype=np.uint8)
    img[:4] = rng.integers(0, 12, (4, 80, 3))  # plenty of pixels on the linear branches
    ref = skcolor.rgb2lab(img)  # float64
    lab = srgb_to_lab(img, dtype=np.float64)
    # L*: skimage uses the same eq. 3.2 linearisation, eq. 3.3 matrix, eq. 3.5 g and Y_r = 1, so the only
    # difference is float64 rounding.
    np.testing.assert_allclose(lab[..., 0], ref[..., 0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(srgb_to_lightness(img, dtype=np.float64), ref[..., 0], rtol=0, atol=1e-10)
    # float32 output: L* <= 100 needs about 1e-5 absolute (float32 eps * 100, plus the cube root)
    np.testing.assert_allclose(srgb_to_lightness(img), ref[..., 0], rtol=0, atol=5e-5)
    # a*, b*: skimage's D65 white is (0.95047, 1, 1.08883), the thesis's (0.950456, 1, 1.088754). Scaling
    # X and Z by the ratio of the whites before skimage's xyz2lab reproduces the thesis exactly ...
    xyz = skcolor.rgb2xyz(img) * (np.array([0.95047, 1.0, 1.08883]) / D65_WHITE)
    np.testing.assert_allclose(lab, skcolor.xyz2lab(xyz), rtol=0, atol=1e-10)
    # ... and against rgb2lab itself the difference is bounded by |g'| <= 7.79 (the slope of g at its
    # threshold) times the change of X/X_r and Z/Z_r: 500 * 7.79 * 1.5e-5 = 0.06 for a*, 200 * 7.79 * 6.4e-5
    # = 0.1 for b*, much tighter for bright pixels.
    x = skcolor.rgb2xyz(img)
    da = 500 * 7.79 * np.abs(x[..., 0] / D65_WHITE[0] - x[..., 0] / 0.95047)
    db = 200 * 7.79 * np.abs(x[..., 2] / D65_WHITE[2] - x[..., 2] / 1.08883)
    assert np.all(np.abs(lab[..., 1] - ref[..., 1]) <= da + 1e-9)
    assert np.all(np.abs(lab[..., 2] - ref[..., 2]) <= db + 1e-9)
    assert np.abs(lab[..., 1:] - ref[..., 1:]).max() > 1e-4  # the whites really differ


def test_uint8_and_float_paths_agree():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (33, 47, 3), dtype=np.uint8)
    a = srgb_to_lightness(img, dtype=np.float64)
    b = srgb_to_lightness(img / 255.0, dtype=np.float64)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-11)
    np.testing.assert_allclose(srgb_to_lightness(img.astype(np.float32) / 255), a, rtol=0, atol=5e-5)
    assert srgb_to_lightness(img).dtype == np.float32 and srgb_to_lightness(img).shape == (33, 47)
    assert srgb_to_lab(img).dtype == np.float32 and srgb_to_lab(img, dtype=np.float64).shape == (33, 47, 3)
    # every uint8 gray level, through the lookup table, against the hand formula
    grays = np.repeat(np.arange(256, dtype=np.uint8)[:, None], 3, axis=1)
    np.testing.assert_allclose(
        srgb_to_lightness(grays, dtype=np.float64), [thesis_lightness(v / 255) for v in range(256)], atol=1e-10
    )


def test_bad_input():
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3\).*got shape \(4, 4\)"):
        srgb_to_lightness(np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match=r"uint8 \(0\.\.255\) or float32/float64.*int64"):
        srgb_to_lab(np.zeros((4, 4, 3), np.int64))
    with pytest.raises(ValueError, match=r"must lie in \[0, 1\]"):
        srgb_to_lightness(np.full((2, 2, 3), 255.0))
    with pytest.raises(ValueError, match=r"dtype must be one of \['float32', 'float64'\]"):
        srgb_to_lightness(np.zeros((2, 2, 3), np.uint8), dtype=np.int32)


def test_uint8_chunks_cover_every_pixel():
    # the uint8 path works in chunks of pixels (cv2 tables per channel, linear branch per chunk): an image
    # of several chunks, the last one partial, with dark pixels (linear branches) in some chunks only
    import tcp.robot.color as color

    rng = np.random.default_rng(2)
    n = 59 * 2300  # two full chunks of 65536 and a partial one
    img = rng.integers(0, 256, (n, 3), dtype=np.uint8).reshape(1, n, 3)
    img[0, 10:500] = rng.integers(0, 10, (490, 3))  # first chunk: L* on eq. 3.5's linear branch
    img[0, -300:] = rng.integers(0, 10, (300, 3))  # last, partial chunk
    assert n > 2 * color._CHUNK and n % color._CHUNK
    img[0, color._CHUNK : 2 * color._CHUNK] = rng.integers(60, 256, (color._CHUNK, 3))  # the middle chunk has none
    ref = srgb_to_lightness(img / 255.0, dtype=np.float64)  # the float path: no chunks, no tables
    assert (ref < 8.0).sum() > 500  # the linear branch (Y <= 0.008856 is L* <= 8) is exercised
    np.testing.assert_allclose(srgb_to_lightness(img, dtype=np.float64), ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(srgb_to_lightness(img), ref, rtol=0, atol=5e-5)
    np.testing.assert_allclose(srgb_to_lightness(img), skcolor.rgb2lab(img)[..., 0], rtol=0, atol=5e-5)
    # a 2-D image is the same per pixel
    np.testing.assert_array_equal(srgb_to_lightness(img.reshape(-1, 59, 3)), srgb_to_lightness(img).reshape(-1, 59))


@pytest.mark.parametrize("dtype, max_ulp", [(np.float32, 2), (np.float64, 4)])
def test_cbrt_nonnegative_is_within_a_few_ulp_of_the_exact_root(dtype, max_ulp):
    rng = np.random.default_rng(5)
    x = np.concatenate([10.0 ** rng.uniform(-30, 30, 100_000), [1.0, 8.0, 27.0, 116.0**3]]).astype(dtype)
    exact = np.cbrt(x.astype(np.float64))
    y = cbrt_nonnegative(x)
    assert y.dtype == dtype and y.shape == x.shape
    ulp = np.spacing(exact.astype(dtype)).astype(np.float64)
    assert np.max(np.abs(y - exact) / ulp) <= max_ulp
    np.testing.assert_array_equal(y[-4:], np.array([1, 2, 3, 116], dtype))  # perfect cubes come out exact
    assert cbrt_nonnegative(np.zeros(3, dtype)).tolist() == [0.0, 0.0, 0.0]
    for n in (1, 2, 3, 4):  # short arrays (a chunk's tail), which OpenCV could take for a scalar
        assert cbrt_nonnegative(np.array([8.0, 27.0, 64.0, 125.0][:n], dtype)).tolist() == [2.0, 3.0, 4.0, 5.0][:n]
    z = x.reshape(-1, 4).copy()
    assert cbrt_nonnegative(z, out=z) is z and np.array_equal(z.reshape(-1), y)  # in place, any shape
