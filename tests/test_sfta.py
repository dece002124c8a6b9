"""SFTA descriptor (SPEC §5): thresholds, binary decomposition, borders, box counting, the stage.

Oracles: scikit-image's threshold_multiotsu / threshold_otsu, a brute-force multi-Otsu, OpenCV's
erosion, a per-box loop, and a literal port of the SFTA authors' MATLAB (loops and all) for the
``authors`` variant.
"""

import itertools
import math
from collections import Counter

import cv2
import numpy as np
import pytest
from skimage import data
from skimage.filters import threshold_multiotsu, threshold_otsu

from tcp.stages import StageSpec
from tcp.stages.descriptor import Sfta, SftaConfig, stage_specs
from tcp.stages.otsu import between_class_variance, gray_histogram, multiotsu_thresholds, recursive_otsu_levels
from tcp.stages.sfta import (
    binary_decomposition,
    border_image,
    box_counting_dimension,
    box_counts,
    level_cuts,
    sfta_feature_names,
    sfta_features,
    sfta_levels,
)

# ---- images -------------------------------------------------------------------------------------


def _bimodal(seed=0):
    r = np.random.default_rng(seed)
    a = np.concatenate([r.normal(70, 12, 3000), r.normal(170, 20, 2000)])
    return np.clip(a, 0, 255).astype(np.uint8).reshape(50, 100)


IMAGES = {
    "camera": lambda: data.camera(),
    "camera_crop": lambda: data.camera()[:250, :100],
    "grass_crop": lambda: data.grass()[:250, :100],
    "grass_crop2": lambda: data.grass()[300:550, 200:300],
    "gravel_crop": lambda: data.gravel()[:250, :100],
    "gravel_crop2": lambda: data.gravel()[250:500, 300:400],
    "random_full": lambda: np.random.default_rng(0).integers(0, 256, (250, 100), dtype=np.uint8),
    "random_narrow": lambda: np.random.default_rng(1).integers(30, 200, (61, 47), dtype=np.uint8),
    "bimodal": lambda: _bimodal(0),
}


def _image(name):
    return np.ascontiguousarray(IMAGES[name]())


def _variance(hist, levels):
    """Between-class variance, written out independently: classes level_{k-1} <= g < level_k."""
    p = np.asarray(hist, dtype=np.float64)
    p = p / p.sum()
    g = np.arange(256)
    mu = (p * g).sum()
    edges = [0] + sorted(int(v) for v in levels) + [256]
    total = 0.0
    for a, b in zip(edges[:-1], edges[1:]):
        w = p[a:b].sum()
        if w > 0:
            total += w * ((p[a:b] * g[a:b]).sum() / w - mu) ** 2
    return total


def _brute_force_multiotsu(hist, n):
    """Lexicographically first maximiser of the between-class variance over all threshold vectors
    in the occupied range (float64, exhaustive)."""
    occ = np.flatnonzero(hist)
    lo, hi = int(occ[0]), int(occ[-1])
    best, arg = -1.0, None
    for ts in itertools.combinations(range(lo, hi), n):
        v = _variance(hist, [t + 1 for t in ts])
        if v > best * (1 + 1e-13):  # strictly better beyond rounding: keeps the first of near-ties
            best, arg = v, ts
    return np.array(arg), best


# ---- multi-Otsu ---------------------------------------------------------------------------------


# scikit-image's search is O(256**(classes-1)): five classes on a few images only, to stay fast
SKIMAGE_CASES = [(name, c) for name in sorted(IMAGES) for c in (3, 4)] + [
    (name, 5) for name in ("bimodal", "camera_crop", "grass_crop", "random_narrow")
]


@pytest.mark.parametrize(("name", "classes"), SKIMAGE_CASES)
def test_multiotsu_equals_skimage(name, classes):
    img = _image(name)
    ours = multiotsu_thresholds(gray_histogram(img), classes - 1)
    np.testing.assert_array_equal(ours, threshold_multiotsu(img, classes=classes))
    assert ours.dtype == np.int64


@pytest.mark.parametrize(
    "img",
    [data.camera()[200:450, 300:400], _bimodal(3)],
    ids=["camera_crop3", "bimodal_seed3"],
)
def test_multiotsu_beats_skimage_where_they_differ(img):
    # scikit-image 0.26 accumulates in float32 and starts its first moment at prob[0] instead of 0,
    # so on these images its 3 thresholds are not the optimum; ours are, by brute force
    img = np.ascontiguousarray(img)
    hist = gray_histogram(img)
    ours = multiotsu_thresholds(hist, 3)
    theirs = threshold_multiotsu(img, classes=4)
    assert not np.array_equal(ours, theirs)
    assert _variance(hist, ours + 1) > _variance(hist, theirs + 1) * (1 + 1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_multiotsu_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    hist = np.zeros(256, dtype=np.int64)
    lo = int(rng.integers(0, 200))
    hist[lo : lo + 40] = rng.integers(0, 50, 40)  # narrow, with some empty bins
    for n in (1, 2, 3):
        expected, best = _brute_force_multiotsu(hist, n)
        ours = multiotsu_thresholds(hist, n)
        assert _variance(hist, ours + 1) == pytest.approx(best, rel=1e-12)
        np.testing.assert_array_equal(ours, expected)


@pytest.mark.parametrize("name", sorted(IMAGES))
def test_multiotsu_variance_never_below_recursive(name):
    img = _image(name)
    hist = gray_histogram(img)
    for n in (2, 3, 8):
        multi = multiotsu_thresholds(hist, n) + 1
        rec = recursive_otsu_levels(hist, n)
        rec_edges = np.floor(level_cuts(rec[rec > 0])).astype(int) + 1  # first gray above each cut
        v_multi, v_rec = _variance(hist, multi), _variance(hist, rec_edges)
        assert v_multi >= v_rec * (1 - 1e-12)
        assert between_class_variance(hist, multi) == pytest.approx(v_multi, rel=1e-12)


def test_multiotsu_ties_and_degenerate_histograms():
    hist = np.zeros(256)
    hist[[20, 21, 120, 121, 220, 221]] = 100
    # any threshold in a gap gives the same partition: the smallest (the last occupied gray) is kept
    np.testing.assert_array_equal(multiotsu_thresholds(hist, 2), [21, 121])
    two = np.zeros(256)
    two[[10, 200]] = 5
    np.testing.assert_array_equal(multiotsu_thresholds(two, 1), [10])
    # fewer distinct values than classes: the extra thresholds take the smallest positions
    np.testing.assert_array_equal(multiotsu_thresholds(two, 3), [0, 1, 10])
    const = np.zeros(256)
    const[77] = 1000
    np.testing.assert_array_equal(multiotsu_thresholds(const, 8), np.arange(8))
    np.testing.assert_array_equal(multiotsu_thresholds(np.zeros(256), 3), [0, 1, 2])
    # exactly as many values as classes: one class per value, as scikit-image does
    three = np.zeros(256)
    three[[5, 90, 91]] = [3, 1, 7]
    np.testing.assert_array_equal(multiotsu_thresholds(three, 2), [5, 90])
    t = multiotsu_thresholds(np.ones(256), 255)
    np.testing.assert_array_equal(t, np.arange(255))


def test_multiotsu_input_errors():
    with pytest.raises(ValueError, match=r"256 bin counts.*got shape \(10,\)"):
        multiotsu_thresholds(np.ones(10), 2)
    with pytest.raises(ValueError, match="non-negative"):
        multiotsu_thresholds(-np.ones(256), 2)
    with pytest.raises(ValueError, match=r"n_thresholds must be in 1\.\.255.*got 0"):
        multiotsu_thresholds(np.ones(256), 0)
    with pytest.raises(ValueError, match="n_thresholds must be an int"):
        recursive_otsu_levels(np.ones(256), 2.5)


# ---- recursive Otsu (the authors') ----------------------------------------------------------------


def _has_unique_otsu_max(hist):
    p = hist / hist.sum()
    omega, mu = np.cumsum(p), np.cumsum(p * np.arange(1, 257))
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (mu[-1] * omega - mu) ** 2 / (omega * (1 - omega))
    return np.count_nonzero(s == np.nanmax(s)) == 1


def test_recursive_root_equals_skimage_otsu_plus_two():
    rng = np.random.default_rng(5)
    checked = 0
    for src in (data.camera(), data.grass(), data.gravel(), data.coins()):
        for _ in range(15):
            y, x = rng.integers(0, src.shape[0] - 120), rng.integers(0, src.shape[1] - 120)
            img = np.ascontiguousarray(src[y : y + 120, x : x + 90])
            hist = gray_histogram(img)
            if not _has_unique_otsu_max(hist):
                continue  # ties: the authors take the mean of the tied positions, skimage the first
            for n in (1, 2, 8):
                root = recursive_otsu_levels(hist, n)[math.ceil((1 + n) / 2) - 1]
                assert root == threshold_otsu(img) + 2
            checked += 1
    assert checked >= 30


def test_recursive_known_answers():
    # a uniform histogram: the root splits in the middle, each half has a tie (mean position)
    np.testing.assert_array_equal(recursive_otsu_levels(np.ones(256), 3), [65.5, 129.0, 193.5])
    # two grays: every split in the gap ties -> the mean; each half holds one gray, no finite maximum
    # (k* = 0), so its level is its own lo
    two = np.zeros(256)
    two[[50, 200]] = 10
    np.testing.assert_array_equal(recursive_otsu_levels(two, 3), [1.0, 126.5, 127.5])
    # one gray: root all-NaN -> level 1; the lower half is bins 1..1 (stops), the upper half walks up
    const = np.zeros(256)
    const[100] = 50
    np.testing.assert_array_equal(recursive_otsu_levels(const, 8), [0, 0, 0, 0, 1, 0, 2, 3])


def test_level_cuts_follow_im2bw():
    g = np.arange(256)
    for level in range(1, 257):
        np.testing.assert_array_equal(g > level_cuts([level])[0], g >= level)
    # non-integer levels (ties) are compared exactly as MATLAB's im2bw(I, L / 256) does
    assert np.flatnonzero(g > level_cuts([126.5])[0])[0] == 127
    assert np.flatnonzero(g > level_cuts([200.5])[0])[0] == 200
    assert np.flatnonzero(g > level_cuts([0])[0])[0] == 1  # an unreached slot: I > 0


# ---- binary decomposition, borders, box counting ------------------------------------------------


def test_binary_decomposition_singles_then_bands():
    img = np.arange(256, dtype=np.uint8).reshape(16, 16)
    levels = np.array([10.0, 100.0, 200.0])
    thesis = binary_decomposition(img, levels, "thesis")
    authors = binary_decomposition(img, levels, "authors")
    assert thesis.shape == (6, 16, 16) and authors.shape == (5, 16, 16)
    expected = [img >= 10, img >= 100, img >= 200, (img >= 10) & (img < 100), (img >= 100) & (img < 200)]
    for got, want in zip(authors, expected):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(thesis[:5], authors)
    np.testing.assert_array_equal(thesis[5], img >= 200)  # level_n <= I <= 255, the last single


def test_border_of_known_arrays():
    full = np.ones((5, 5), bool)
    assert not border_image(full).any()  # the patch's own edge is not a border
    holed = full.copy()
    holed[2, 2] = False
    ring = np.zeros((5, 5), bool)
    ring[1:4, 1:4] = True
    ring[2, 2] = False
    np.testing.assert_array_equal(border_image(holed), ring)
    corner = np.zeros((7, 7), bool)
    corner[:5, :5] = True  # touches the top and left edges of the patch
    want = np.zeros((7, 7), bool)
    want[4, :5] = True
    want[:5, 4] = True
    np.testing.assert_array_equal(border_image(corner), want)
    diag = np.ones((3, 3), bool)
    diag[0, 0] = False  # an 8-neighbour (diagonal) zero makes (1, 1) a border pixel
    np.testing.assert_array_equal(border_image(diag), [[0, 1, 0], [1, 1, 0], [0, 0, 0]])
    assert not border_image(np.zeros((4, 4), bool)).any()


def test_border_matches_opencv_erosion():
    rng = np.random.default_rng(2)
    for shape in [(250, 100), (17, 33), (1, 9), (2, 2)]:
        b = rng.random(shape) < 0.6
        eroded = cv2.erode(b.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=1)
        np.testing.assert_array_equal(border_image(b), b & (eroded == 0))
    stack = rng.random((3, 20, 30)) < 0.5
    np.testing.assert_array_equal(border_image(stack), np.stack([border_image(s) for s in stack]))


def _box_counts_loop(img):
    """Reference: the authors' box counting, one box at a time."""
    h, w = img.shape
    n = 2 ** math.ceil(math.log2(max(h, w))) if max(h, w) > 1 else 1
    padded = np.zeros((n, n), bool)
    padded[:h, :w] = img
    sizes, counts = [], []
    s = n
    while s >= 1:
        c = 0
        for r in range(0, n, s):
            for q in range(0, n, s):
                if padded[r : r + s, q : q + s].any():
                    c += 1
        sizes.append(s)
        counts.append(c)
        s //= 2
    return np.array(sizes[::-1]), np.array(counts[::-1])


def test_box_counts_match_per_box_loop():
    rng = np.random.default_rng(3)
    for shape, density in [((250, 100), 0.02), ((37, 91), 0.1), ((1, 5), 0.5), ((3, 1), 0.7), ((64, 64), 0.001)]:
        img = rng.random(shape) < density
        sizes, counts = box_counts(img)
        ref_sizes, ref_counts = _box_counts_loop(img)
        np.testing.assert_array_equal(sizes, ref_sizes)
        np.testing.assert_array_equal(counts, ref_counts)
        if counts[0] > 0:
            slope = np.polyfit(np.log(1.0 / ref_sizes), np.log(ref_counts), 1)[0]
            assert box_counting_dimension(img) == pytest.approx(slope, abs=1e-12)


@pytest.mark.parametrize("k", [3, 5, 7])
def test_box_counting_dimension_known_answers(k):
    n = 2**k
    assert box_counting_dimension(np.ones((n, n), bool)) == pytest.approx(2.0, abs=1e-12)
    line = np.zeros((n, n), bool)
    line[3] = True
    assert box_counting_dimension(line) == pytest.approx(1.0, abs=1e-12)
    i, j = np.indices((n, n))
    gasket = (i & j) == 0
    assert box_counting_dimension(gasket) == pytest.approx(math.log(3) / math.log(2), abs=1e-9)
    assert box_counting_dimension(np.zeros((n, n), bool)) == 0.0


def test_box_counting_pads_to_a_power_of_two():
    # a filled 5x3 image sits in an 8x8 square: N(1)=15, N(2)=6, N(4)=2, N(8)=1
    sizes, counts = box_counts(np.ones((5, 3), bool))
    np.testing.assert_array_equal(sizes, [1, 2, 4, 8])
    np.testing.assert_array_equal(counts, [15, 6, 2, 1])
    assert box_counting_dimension(np.ones((1, 1), bool)) == 0.0  # a single box size: no slope
    with pytest.raises(ValueError, match=r"non-empty 2-D binary image, got shape \(3,\)"):
        box_counts(np.ones(3, bool))


# ---- the whole descriptor -----------------------------------------------------------------------


def _sfta_by_composition(patch, n, variant, thresholds):
    levels = sfta_levels(patch, n, thresholds)
    out = []
    for b in binary_decomposition(patch, levels, variant):
        border = border_image(b)
        fd = box_counting_dimension(border)
        if variant == "thesis":
            out.append(fd)
        else:
            area = int(border.sum())
            out += [fd, float(patch[border].mean()) if area else 0.0, float(area)]
    return np.array(out)


@pytest.mark.parametrize(
    ("variant", "thresholds"), [("thesis", "multiotsu"), ("thesis", "recursive"), ("authors", "recursive")]
)
def test_sfta_equals_composition_of_the_steps(variant, thresholds):
    rng = np.random.default_rng(4)
    gappy = (rng.integers(0, 8, (40, 70)) * 30).astype(np.uint8)  # 8 grays with gaps: tied levels
    patches = [_image("gravel_crop"), _image("camera_crop"), gappy, np.full((9, 13), 200, np.uint8)]
    for patch in patches:
        for n in (1, 3, 8):
            np.testing.assert_allclose(
                sfta_features(patch, n, variant, thresholds),
                _sfta_by_composition(patch, n, variant, thresholds),
                rtol=0,
                atol=1e-12,
            )
    assert not np.all(np.mod(recursive_otsu_levels(gray_histogram(gappy), 8), 1) == 0)  # ties really occurred


# A literal port of the authors' MATLAB (sfta.m, otsurec.m, findBorders.m, hausDim.m), loops and all.


def _m_otsu(counts):
    p = counts / counts.sum()
    omega = np.cumsum(p)
    mu = np.cumsum(p * np.arange(1, counts.size + 1))
    mu_t = mu[-1]
    s = (mu_t * omega - mu) ** 2 / (omega * (1 - omega))
    if np.all(np.isnan(s)):
        return 0
    maxval = np.nanmax(s)
    if not np.isfinite(maxval):
        return 0
    return np.mean(np.nonzero(s == maxval)[0] + 1)


def _m_otsurec(img, ttotal):
    counts = np.bincount(img.ravel(), minlength=256).astype(float)
    T = np.zeros(ttotal)

    def helper(lower_bin, upper_bin, t_lower, t_upper):
        if t_upper < t_lower or lower_bin >= upper_bin:
            return
        level = _m_otsu(counts[math.ceil(lower_bin) - 1 : math.ceil(upper_bin)]) + lower_bin
        insert = math.ceil((t_lower + t_upper) / 2)
        T[insert - 1] = level / 256
        helper(lower_bin, level, t_lower, insert - 1)
        helper(level + 1, upper_bin, insert + 1, t_upper)

    with np.errstate(divide="ignore", invalid="ignore"):
        helper(1, 256, 1, ttotal)
    return T


def _m_find_borders(b):
    h, w = b.shape
    padded = np.ones((h + 2, w + 2), bool)
    padded[1:-1, 1:-1] = b
    out = np.zeros((h, w), bool)
    for r in range(h):
        for c in range(w):
            if padded[r + 1, c + 1] and not padded[r : r + 3, c : c + 3].all():
                out[r, c] = True
    return out


def _m_haus_dim(b):
    sizes, counts = _box_counts_loop(b)
    with np.errstate(divide="ignore"):
        if counts[0] == 0:
            return np.nan
        return np.polyfit(np.log(1.0 / sizes), np.log(counts), 1)[0]


def _m_sfta(img, nt):
    T = _m_otsurec(img, nt)
    D = []
    for t in range(nt):
        b = _m_find_borders(img > 255 * T[t])  # im2bw(I, T(t))
        vals = img[b].astype(float)
        D += [_m_haus_dim(b), vals.mean() if vals.size else np.nan, vals.size]
    T = np.append(T, 1.0)
    for t in range(nt - 1):
        b = _m_find_borders((img > T[t] * 255) & (img < T[t + 1] * 255))
        vals = img[b].astype(float)
        D += [_m_haus_dim(b), vals.mean() if vals.size else np.nan, vals.size]
    return np.array(D, dtype=float)


@pytest.mark.parametrize("case", ["gravel", "grass", "gappy", "constant"])
def test_authors_variant_reproduces_the_authors_code(case):
    rng = np.random.default_rng(6)
    patch = {
        "gravel": lambda: data.gravel()[100:137, 200:223],
        "grass": lambda: data.grass()[:30, :41],
        "gappy": lambda: (rng.integers(0, 6, (25, 19)) * 40 + 20).astype(np.uint8),
        "constant": lambda: np.full((12, 7), 90, np.uint8),
    }[case]()
    patch = np.ascontiguousarray(patch)
    expected = _m_sfta(patch, 8)
    ours = sfta_features(patch, 8, variant="authors", thresholds="recursive")
    assert ours.shape == (45,)
    # the authors' code gives NaN for an empty border image; SFTA here gives FD 0 and mean gray 0
    nan = np.isnan(expected)
    np.testing.assert_array_equal(ours[nan], 0.0)
    np.testing.assert_allclose(ours[~nan], expected[~nan], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(
        recursive_otsu_levels(gray_histogram(patch), 8) / 256, _m_otsurec(patch, 8)
    )  # thresholds exact


def _loop_sfta_thesis(img, nt, thresholds):
    """Reference for ``variant='thesis'``, pixel by pixel and box by box: the levels (multi-Otsu
    thresholds + 1, or the recursive levels), n_t singles I >= level_i, bands level_i <= I < level_{i+1},
    and the thesis's last band level_n <= I <= 255; each image's border pixel by pixel
    (:func:`_m_find_borders`), its box counts box by box (:func:`_box_counts_loop`), FD by np.polyfit."""
    hist = np.bincount(img.ravel(), minlength=256)
    if thresholds == "multiotsu":
        levels = [int(t) + 1 for t in multiotsu_thresholds(hist, nt)]
    else:
        levels = list(recursive_otsu_levels(hist, nt))
    h, w = img.shape
    cut = [(lv / 256) * 255 for lv in levels]  # im2bw's comparison; I >= level for integer levels
    images = []
    for i in range(nt):
        images.append([[img[r, c] > cut[i] for c in range(w)] for r in range(h)])
    for i in range(nt - 1):
        images.append([[cut[i] < img[r, c] < cut[i + 1] for c in range(w)] for r in range(h)])
    images.append([[img[r, c] > cut[nt - 1] for c in range(w)] for r in range(h)])  # band n_t: I <= 255 always
    out = []
    for b in images:
        border = _m_find_borders(np.array(b, dtype=bool))
        if not border.any():
            out.append(0.0)  # SPEC §5: empty border image -> FD 0
            continue
        sizes, counts = _box_counts_loop(border)
        out.append(np.polyfit(np.log(1.0 / sizes), np.log(counts), 1)[0])
    return np.array(out)


@pytest.mark.parametrize("thresholds", ["multiotsu", "recursive"])
def test_thesis_variant_against_a_per_box_loop(thresholds):
    rng = np.random.default_rng(8)
    cases = {
        "gravel": data.gravel()[60:124, 300:340],  # 64 x 40, a real texture
        "grass": data.grass()[200:250, 100:120],  # 50 x 20: pads to 64 x 64
        "gappy": (rng.integers(0, 7, (33, 45)) * 37 + 5).astype(np.uint8),  # ties, empty bins, empty bands
    }
    for name, patch in cases.items():
        patch = np.ascontiguousarray(patch)
        ref = _loop_sfta_thesis(patch, 8, thresholds)
        got = sfta_features(patch, 8, "thesis", thresholds)
        assert got.shape == (16,)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12, err_msg=name)
    # the stage gives the same vectors, patch by patch
    X = Sfta(thresholds=thresholds).transform(np.stack([cases["gravel"], cases["gravel"][::-1]]))
    np.testing.assert_allclose(
        X[1], _loop_sfta_thesis(np.ascontiguousarray(cases["gravel"][::-1]), 8, thresholds), rtol=0, atol=1e-12
    )


def test_sfta_shapes_and_names():
    patch = _image("gravel_crop")
    x = sfta_features(patch)
    assert x.shape == (16,) and x.dtype == np.float64 and np.all(np.isfinite(x))
    assert np.all((x > 0.5) & (x < 2.0))  # borders of a textured patch: between a curve and a plane
    y = sfta_features(patch, variant="authors", thresholds="recursive")
    assert y.shape == (45,)
    assert np.all((y[1::3] >= 0) & (y[1::3] <= 255))  # mean gray
    assert np.all(y[2::3] == np.round(y[2::3]))  # border pixel counts
    assert sfta_features(patch, 3).shape == (6,)
    assert sfta_features(patch, 3, "authors", "recursive").shape == (15,)
    names = sfta_feature_names(8, "thesis")
    assert len(names) == 16 and names[0] == "sfta_fd_single1" and names[-1] == "sfta_fd_band8"
    names = sfta_feature_names(8, "authors")
    assert len(names) == 45 and names[:3] == ["sfta_single1_fd", "sfta_single1_mean", "sfta_single1_area"]
    assert names[-1] == "sfta_band7_area"
    # the thesis's extra band is the last single again
    assert x[-1] == x[7]


def test_sfta_stage_contract():
    stage = Sfta()
    assert stage.trainable is False and stage.colour is False and stage.dim == 16
    assert stage.fit(None, None) is stage
    rng = np.random.default_rng(7)
    patches = rng.integers(0, 256, (4, 250, 100), dtype=np.uint8)
    patches[1] = _image("gravel_crop")
    X = stage.transform(patches)
    assert X.shape == (4, 16) and X.dtype == np.float64 and np.all(np.isfinite(X))
    np.testing.assert_array_equal(X, stage.transform(patches.copy()))  # deterministic
    np.testing.assert_array_equal(X[1], sfta_features(patches[1]))
    assert stage.transform(np.zeros((0, 250, 100), np.uint8)).shape == (0, 16)
    assert stage.feature_names() == sfta_feature_names(8, "thesis")
    authors = Sfta(variant="authors", thresholds="recursive")
    assert authors.dim == 45 and authors.transform(patches).shape == (4, 45)
    assert len(authors.feature_names()) == 45


def test_sfta_stage_records_empty_borders():
    stage = Sfta()
    assert stage.notes == Counter()
    const = np.full((2, 30, 20), 128, np.uint8)
    X = stage.transform(const)
    np.testing.assert_array_equal(X, 0.0)  # every binary image is all 0 or all 1: no border at all
    assert stage.notes["empty_border"] == 32
    stage.transform(_image("gravel_crop")[None])
    assert stage.notes["empty_border"] == 32  # a textured patch has a border in every image


def test_sfta_errors_name_what_was_expected():
    stage = Sfta()
    with pytest.raises(ValueError, match=r"\(N, h, w\) and dtype uint8, got shape \(4, 5\) and dtype uint8"):
        stage.transform(np.zeros((4, 5), np.uint8))
    with pytest.raises(ValueError, match=r"dtype uint8, got shape \(1, 4, 5\) and dtype float64"):
        stage.transform(np.zeros((1, 4, 5)))
    with pytest.raises(ValueError, match=r"one gray patch of shape \(h, w\) and dtype uint8, got shape \(4, 5, 3\)"):
        sfta_features(np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(ValueError, match=r"variant 'matlab' is unknown; allowed values: \['thesis', 'authors'\]"):
        Sfta(variant="matlab")
    with pytest.raises(ValueError, match=r"thresholds 'otsu' is unknown; allowed values: \['multiotsu', 'recursive'\]"):
        sfta_features(np.zeros((4, 5), np.uint8), thresholds="otsu")
    with pytest.raises(ValueError, match=r"needs thresholds='recursive'.*allowed combinations"):
        Sfta(variant="authors", thresholds="multiotsu")
    with pytest.raises(ValueError, match="n_thresholds must be in 1..255"):
        Sfta(n_thresholds=300)


def test_stage_spec_and_config():
    (spec,) = stage_specs()
    assert isinstance(spec, StageSpec) and spec.kind == "descriptor" and spec.name == "sfta"
    cfg = SftaConfig()
    assert cfg._target_ == "tcp.stages.descriptor.Sfta"
    assert (cfg.n_thresholds, cfg.variant, cfg.thresholds) == (8, "thesis", None)
    stage = Sfta(**{k: v for k, v in vars(cfg).items() if k != "_target_"})
    assert stage.dim == 16 and stage.thresholds == "multiotsu"
    authors = Sfta(variant="authors")  # the variant's own threshold method by default
    assert authors.thresholds == "recursive" and authors.dim == 45
