"""The stage contract suite: one set of tests over every registered stage of each kind.

Like Hydra's launcher-plugin conformance suite: every stage that ``tcp.core.plugins.discover_stages()``
finds — built in or from any installed plugin distribution — is built from its *default* config
(``plugins.instantiate(OmegaConf.structured(spec.config))``) and checked against its kind's contract,
the docstring / Protocol of ``tcp.stages.<kind>``: shapes, dtypes, determinism (two instances of the
same config give identical outputs), and a ``ValueError`` naming what was expected on bad input.

A new plugin is covered by installing it and running ``pytest tests/test_stage_contract.py``; select
one stage with ``-k lbp``. At the end: known-answer tests of the LBP plugin (``plugins/lbp``), reached
through the registry like any other stage.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from omegaconf import OmegaConf

from tcp.core import plugins
from tcp.gp.predictive import Prediction
from tcp.robot.camera import thesis_calibration
from tcp.robot.geometry import RobotGeometry
from tcp.stages import KINDS
from tcp.stages.roi import RoiPatches, WheelTrackRoi
from tcp.stages.tnud import TnudResult, roi_pixels, tnud_labels

STAGES = plugins.discover_stages()


def of_kind(kind):
    return [r for r in STAGES if r.spec.kind == kind]


def stage_id(r):
    return f"{r.group}/{r.spec.name}"


def build(r, **overrides):
    """The stage built from its default config (the options a user gets with ``<group>=<name>``)."""
    cfg = OmegaConf.structured(r.spec.config)
    for key, value in overrides.items():
        cfg[key] = value
    return plugins.instantiate(cfg)


def each(kind):
    return pytest.mark.parametrize("stage", of_kind(kind), ids=stage_id)


# ---- every stage ----------------------------------------------------------------------------------


def test_every_kind_has_a_registered_stage():
    assert {r.spec.kind for r in STAGES} == set(KINDS)


@pytest.mark.parametrize("stage", STAGES, ids=stage_id)
def test_default_config_is_complete_and_builds(stage):
    cfg = OmegaConf.structured(stage.spec.config)
    assert OmegaConf.missing_keys(cfg) == set(), "every option needs a default (options live beside the code)"
    assert isinstance(cfg._target_, str) and "." in cfg._target_
    assert stage.spec.description, "tcp plugins shows a one-line description"
    # the config survives YAML (what a run saves and `tcp predict` reads back)
    again = OmegaConf.create(OmegaConf.to_yaml(cfg))
    assert OmegaConf.to_container(again) == OmegaConf.to_container(cfg)
    assert build(stage) is not None


# ---- descriptor: (N, h, w) uint8 -> (N, d) float64 --------------------------------------------------

PATCH_SHAPE = (96, 48)  # small, and not square, so h and w cannot be swapped unnoticed


def make_patches(n, colour, seed=0):
    """Textured patches: a gradient, blobs and noise, so features differ between patches."""
    rng = np.random.default_rng(seed)
    h, w = PATCH_SHAPE
    rows, cols = np.mgrid[0:h, 0:w]
    out = []
    for i in range(n):
        base = 60 + 40 * np.sin(rows / (3 + i) + cols / (5 + 2 * i)) + rng.normal(0, 8 + 6 * i, (h, w))
        base += 50 * ((rows // (8 + i) + cols // 6) % 2)
        out.append(np.clip(base, 0, 255))
    gray = np.stack(out).astype(np.uint8)
    if colour:
        return np.stack([gray, np.roll(gray, 3, axis=1), 255 - gray], axis=-1)
    return gray


def fitted_descriptor(stage, patches):
    d = build(stage)
    if d.trainable:
        y = np.linspace(0.1, 1.0, len(patches))
        assert d.fit(patches, y) is d
    else:
        assert d.fit(patches, None) is d
    return d


@each("descriptor")
def test_descriptor_attributes(stage):
    d = build(stage)
    assert isinstance(d.trainable, bool) and isinstance(d.colour, bool)
    assert isinstance(d.dim, int) and not isinstance(d.dim, bool) and d.dim >= 1
    if not d.trainable:  # a trainable stage may only know its names once fitted
        names = d.feature_names()
        assert len(names) == d.dim and all(isinstance(n, str) and n for n in names)
        assert len(set(names)) == d.dim, "feature names must be unique"


@each("descriptor")
def test_descriptor_transform_shape_dtype(stage):
    patches = make_patches(6, build(stage).colour)
    d = fitted_descriptor(stage, patches)
    X = d.transform(patches)
    assert isinstance(X, np.ndarray) and X.dtype == np.float64
    assert X.shape == (6, d.dim)
    assert np.all(np.isfinite(X))
    assert len(d.feature_names()) == d.dim
    assert not np.all(X == X[0]), "six different textures gave six identical feature vectors"


@each("descriptor")
def test_descriptor_empty_batch(stage):
    patches = make_patches(4, build(stage).colour)
    d = fitted_descriptor(stage, patches)
    X = d.transform(patches[:0])
    assert X.shape == (0, d.dim) and X.dtype == np.float64


@each("descriptor")
def test_descriptor_is_deterministic(stage):
    patches = make_patches(5, build(stage).colour)
    a = fitted_descriptor(stage, patches)
    b = fitted_descriptor(stage, patches)
    Xa = a.transform(patches)
    np.testing.assert_array_equal(Xa, b.transform(patches))
    np.testing.assert_array_equal(Xa, a.transform(patches))


@each("descriptor")
def test_descriptor_rows_do_not_depend_on_the_batch(stage):
    # the feature cache and the workers transform in chunks: a patch's row must not depend on its batch
    # (a tolerance, not equality, so a float32 network may batch its convolutions differently)
    patches = make_patches(5, build(stage).colour)
    d = fitted_descriptor(stage, patches)
    X = d.transform(patches)
    parts = np.concatenate([d.transform(patches[:2]), d.transform(patches[2:])])
    np.testing.assert_allclose(parts, X, rtol=1e-5, atol=1e-7)


@each("descriptor")
def test_descriptor_rejects_the_wrong_dtype(stage):
    patches = make_patches(3, build(stage).colour)
    d = fitted_descriptor(stage, patches)
    with pytest.raises(ValueError, match=r"(?s)uint8.*float32|float32.*uint8") as e:
        d.transform(patches.astype(np.float32))
    assert "shape" in str(e.value), f"say the expected shape too: {e.value}"


@each("descriptor")
def test_descriptor_rejects_the_wrong_shape(stage):
    colour = build(stage).colour
    patches = make_patches(3, colour)
    d = fitted_descriptor(stage, patches)
    expected = r"\(N, h, w, 3\)" if colour else r"\(N, h, w\)"
    with pytest.raises(ValueError, match=expected):
        d.transform(patches[0])  # one patch without the batch axis
    wrong_channels = patches[..., 0] if colour else make_patches(3, True)  # gray for RGB and vice versa
    with pytest.raises(ValueError, match=expected):
        d.transform(wrong_channels)


# ---- roi: image + calibration -> two rectified patches (+ polygons) ----------------------------------


@pytest.fixture(scope="module")
def camera():
    return thesis_calibration(), RobotGeometry()


@pytest.fixture(scope="module")
def frame_1080p():
    """A 1920 x 1080 RGB frame: smooth shading, a bright and a dark blob, and noise."""
    rng = np.random.default_rng(7)
    rows, cols = np.mgrid[0:1080, 0:1920].astype(np.float32)
    gray = 90 + 30 * np.sin(cols / 97.0) * np.cos(rows / 53.0)
    gray += 90 * np.exp(-((cols - 620) ** 2 + (rows - 900) ** 2) / (2 * 40.0**2))
    gray -= 60 * np.exp(-((cols - 1350) ** 2 + (rows - 820) ** 2) / (2 * 25.0**2))
    rgb = np.stack([gray, 0.9 * gray + 10, 0.7 * gray + 20], axis=-1) + rng.normal(0, 6, (1080, 1920, 3))
    return np.clip(rgb, 0, 255).astype(np.uint8)


@each("roi")
def test_roi_geometry(stage, camera):
    cal, robot = camera
    roi = build(stage)
    z_near, z_far = roi.ground_interval(cal)
    assert math.isfinite(z_near) and math.isfinite(z_far) and 0 < z_near < z_far
    poly = roi.polygons(cal, robot)
    assert poly.shape == (2, 4, 2) and poly.dtype == np.float64 and np.all(np.isfinite(poly))
    left, right = poly
    assert left[:, 0].mean() < right[:, 0].mean(), "left ROI first"
    for p in poly:  # near-left, near-right, far-right, far-left: the near edge is lower in the image
        assert p[0, 0] < p[1, 0] and p[3, 0] < p[2, 0]
        assert min(p[0, 1], p[1, 1]) > max(p[2, 1], p[3, 1])


@each("roi")
def test_roi_extract_shape_dtype(stage, camera, frame_1080p):
    cal, robot = camera
    roi = build(stage)
    out = roi.extract(frame_1080p, cal, robot)
    assert isinstance(out, RoiPatches)
    p = out.patches
    assert p.dtype == np.uint8 and p.shape[0] == 2 and p.shape[1] >= 1 and p.shape[2] >= 1
    assert p.ndim == (4 if roi.colour else 3) and (not roi.colour or p.shape[3] == 3)
    np.testing.assert_array_equal(out.polygons, roi.polygons(cal, robot))
    assert not np.all(p == p.flat[0])


@each("roi")
def test_roi_of_a_constant_image_is_constant(stage, camera):
    cal, robot = camera
    out = build(stage).extract(np.full((1080, 1920, 3), 77, np.uint8), cal, robot)
    assert np.all(out.patches == 77)


@each("roi")
def test_roi_is_deterministic(stage, camera, frame_1080p):
    cal, robot = camera
    a = build(stage).extract(frame_1080p, cal, robot)
    b = build(stage).extract(frame_1080p, cal, robot)
    np.testing.assert_array_equal(a.patches, b.patches)
    np.testing.assert_array_equal(a.polygons, b.polygons)


@each("roi")
def test_roi_rejects_bad_images(stage, camera, frame_1080p):
    cal, robot = camera
    roi = build(stage)
    with pytest.raises(ValueError, match="uint8"):
        roi.extract(frame_1080p.astype(np.float32), cal, robot)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        roi.extract(frame_1080p[..., 0], cal, robot)
    with pytest.raises(ValueError, match=r"(?s)640.*1920|1920.*640"):
        roi.extract(frame_1080p[:480, :640], cal, robot)


@pytest.mark.parametrize("roi_stage", of_kind("roi"), ids=stage_id)
@pytest.mark.parametrize("descriptor_stage", of_kind("descriptor"), ids=stage_id)
def test_roi_patches_feed_every_descriptor(roi_stage, descriptor_stage, camera, frame_1080p):
    cal, robot = camera
    d = build(descriptor_stage)
    roi = build(roi_stage, colour=d.colour) if "colour" in roi_stage.spec.config.__dataclass_fields__ else build(roi_stage)
    if roi.colour != d.colour:
        pytest.skip(f"{stage_id(roi_stage)} cannot give colour={d.colour} patches")
    patches = roi.extract(frame_1080p, cal, robot).patches
    if d.trainable:
        d.fit(np.concatenate([patches] * 3), np.linspace(0, 1, 6))
    X = d.transform(patches)
    assert X.shape == (2, d.dim) and np.all(np.isfinite(X))


# ---- tnud: image + two ROI polygons -> TnudResult --------------------------------------------------


@pytest.fixture(scope="module")
def roi_polygons(camera):
    cal, robot = camera
    return WheelTrackRoi().polygons(cal, robot)  # the thesis's trapezoids on the 1080p image


@each("tnud")
def test_tnud_attributes(stage):
    t = build(stage)
    assert isinstance(t.enabled, bool)
    assert isinstance(float(t.cd_gate), float) and isinstance(float(t.pixel_gate), float)
    assert t.scope in ("frame", "roi")


@each("tnud")
def test_tnud_result_shapes_dtypes(stage, frame_1080p, roi_polygons):
    t = build(stage)
    r = t(frame_1080p, roi_polygons)
    assert isinstance(r, TnudResult)
    assert r.top_cd.ndim == 2 and r.top_cd.shape[0] == 2 and r.top_cd.shape[1] >= 1
    assert r.top_cd.dtype == np.float32
    assert np.all(np.diff(r.top_cd, axis=1) <= 0), "top_cd must be descending per ROI"
    assert not np.any(np.isnan(r.top_cd))
    assert r.roi_pixels.shape == (2,) and r.roi_pixels.dtype == np.int64
    np.testing.assert_array_equal(r.roi_pixels, roi_pixels(roi_polygons, frame_1080p.shape[:2]))
    label = t.label(r)
    assert label.shape == (2,) and label.dtype == bool
    # the stored values reproduce the stage's own decision (what a CD-gate sweep relies on)
    np.testing.assert_array_equal(label, tnud_labels(r.top_cd[None], r.roi_pixels[None], t.cd_gate, t.pixel_gate, t.scope)[0])


@each("tnud")
def test_tnud_is_deterministic(stage, frame_1080p, roi_polygons):
    a = build(stage)(frame_1080p, roi_polygons)
    b = build(stage)(frame_1080p, roi_polygons)
    np.testing.assert_array_equal(a.top_cd, b.top_cd)
    np.testing.assert_array_equal(a.roi_pixels, b.roi_pixels)


@each("tnud")
def test_tnud_rejects_bad_input(stage, frame_1080p, roi_polygons):
    t = build(stage)
    with pytest.raises(ValueError, match="uint8"):
        t(frame_1080p.astype(np.float32), roi_polygons)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        t(frame_1080p[..., 0], roi_polygons)
    with pytest.raises(ValueError, match=r"\(2, 4, 2\)"):
        t(frame_1080p, roi_polygons[0])


# ---- motion: segment (K,) float64 g, fs Hz -> one finite float ---------------------------------------

FS = 100.0  # Hz, the simulator's IMU rate


@pytest.fixture(scope="module")
def segment():
    rng = np.random.default_rng(3)
    t = np.arange(128) / FS
    return 1.0 + 0.2 * np.sin(2 * np.pi * 7 * t) + 0.05 * rng.normal(size=t.size)


@each("motion")
def test_motion_returns_a_finite_float(stage, segment):
    m = build(stage)
    assert isinstance(m.unit, str) and m.unit
    before = segment.copy()
    v = m(segment, FS)
    assert isinstance(v, float) and math.isfinite(v)
    np.testing.assert_array_equal(segment, before)  # the input is not modified


@each("motion")
def test_motion_is_deterministic(stage, segment):
    assert build(stage)(segment, FS) == build(stage)(segment, FS)


@each("motion")
def test_motion_rejects_bad_segments(stage, segment):
    m = build(stage)
    with pytest.raises(ValueError, match=r"(?i)empty|shape"):
        m(np.zeros(0), FS)
    with pytest.raises(ValueError, match=r"(?i)1-D|shape"):
        m(np.stack([segment, segment]), FS)
    bad = segment.copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match=r"(?i)finite|nan"):
        m(bad, FS)


# ---- regressor: fit(X, y) / predict(X) -> Prediction ------------------------------------------------


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(11)
    X = rng.normal(size=(30, 3))
    y = np.sin(X[:, 0]) + 0.5 * X[:, 1] + 0.1 * rng.normal(size=30)
    X_new = rng.normal(size=(7, 3))
    return X, y, X_new


def _plain(value):
    """True for what get_state may hold: plain values, numpy arrays, and dicts/lists of them."""
    if isinstance(value, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in value.items())
    if isinstance(value, (list, tuple)):
        return all(_plain(v) for v in value)
    return value is None or isinstance(value, (bool, int, float, str, np.ndarray, np.generic))


def check_prediction(pred, m):
    assert isinstance(pred, Prediction)
    for name in ("mean", "std_f", "std_y"):
        a = getattr(pred, name)
        assert isinstance(a, np.ndarray) and a.shape == (m,) and a.dtype == np.float64, name
        assert np.all(np.isfinite(a)), name
    assert np.all(pred.std_f >= 0) and np.all(pred.std_y >= pred.std_f)


@each("regressor")
def test_regressor_fit_predict(stage, problem):
    X, y, X_new = problem
    reg = build(stage)
    assert reg.fit(X, y) is reg
    check_prediction(reg.predict(X_new), 7)
    fit_rmse = np.sqrt(np.mean((reg.predict(X).mean - y) ** 2))
    assert fit_rmse < y.std(), "the fit explains none of a smooth target"
    info = reg.info()
    assert isinstance(info, dict) and all(isinstance(k, str) and isinstance(v, (bool, int, float, str)) for k, v in info.items())


@each("regressor")
def test_regressor_is_deterministic(stage, problem):
    X, y, X_new = problem
    a = build(stage).fit(X, y).predict(X_new)
    b = build(stage).fit(X, y).predict(X_new)
    for name in ("mean", "std_f", "std_y"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


@each("regressor")
def test_regressor_state_round_trip(stage, problem):
    X, y, X_new = problem
    reg = build(stage).fit(X, y)
    state = reg.get_state()
    assert isinstance(state, dict) and _plain(state), "get_state must hold plain values and numpy arrays only"
    again = type(reg).from_state(state)
    a, b = reg.predict(X_new), again.predict(X_new)
    for name in ("mean", "std_f", "std_y"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-10, atol=1e-12)


@each("regressor")
def test_regressor_rejects_bad_input(stage, problem):
    X, y, X_new = problem
    reg = build(stage)
    bad = X.copy()
    bad[4, 1] = np.nan
    with pytest.raises(ValueError, match=r"(?i)finite"):
        reg.fit(bad, y)
    bad_y = y.copy()
    bad_y[2] = np.inf
    with pytest.raises(ValueError, match=r"(?i)finite"):
        reg.fit(X, bad_y)
    with pytest.raises(ValueError, match=r"\(30,\)"):
        reg.fit(X, y[:-1])
    with pytest.raises(ValueError, match=r"(?i)2-D|shape"):
        reg.fit(X[:, 0], y)
    with pytest.raises(ValueError):
        reg.fit(X[:0], y[:0])  # no samples
    reg.fit(X, y)
    with pytest.raises(ValueError, match="features"):
        reg.predict(X_new[:, :2])


@pytest.mark.parametrize("kernel", of_kind("kernel"), ids=stage_id)
@pytest.mark.parametrize(
    "stage", [r for r in of_kind("regressor") if "kernel" in r.spec.config.__dataclass_fields__], ids=stage_id
)
def test_regressor_takes_every_kernel(stage, kernel, problem):
    X, y, X_new = problem
    cfg = OmegaConf.structured(stage.spec.config)
    cfg.kernel = OmegaConf.structured(kernel.spec.config)
    reg = plugins.instantiate(cfg).fit(X, y)
    check_prediction(reg.predict(X_new), 7)
    assert type(reg.kernel).__name__ == kernel.spec.config._target_.rsplit(".", 1)[1]


# ---- kernel: build(d) -> a GPyTorch kernel ----------------------------------------------------------


def _gram(kernel, X):
    import torch

    k = kernel.build(X.shape[1])
    with torch.no_grad():
        return k(torch.as_tensor(X, dtype=torch.float64)).to_dense().numpy()


@each("kernel")
def test_kernel_builds_a_psd_float64_covariance(stage, problem):
    import gpytorch

    X = problem[0][:8]
    k = build(stage)
    assert isinstance(k.build(3), gpytorch.kernels.Kernel)
    K = _gram(k, X)
    assert K.shape == (8, 8) and K.dtype == np.float64
    np.testing.assert_allclose(K, K.T, rtol=0, atol=1e-12)
    assert np.all(np.diag(K) > 0) and np.linalg.eigvalsh(K).min() > -1e-9


@each("kernel")
def test_kernel_is_deterministic_and_rebuilds_from_its_config(stage, problem):
    X = problem[0][:8]
    k = build(stage)
    K = _gram(k, X)
    np.testing.assert_array_equal(K, _gram(build(stage), X))
    config = k.get_config()  # what a saved model stores to rebuild the kernel
    assert _plain(config)
    np.testing.assert_array_equal(K, _gram(type(k)(**config), X))


@each("kernel")
def test_kernel_rejects_no_features(stage):
    with pytest.raises(ValueError, match=">= 1"):
        build(stage).build(0)


# ---- the LBP plugin (plugins/lbp), through the registry ----------------------------------------------


@pytest.fixture(scope="module")
def lbp_stage():
    found = [r for r in of_kind("descriptor") if r.spec.name == "lbp"]
    if not found:
        pytest.skip("the LBP plugin is not installed: pip install -e plugins/lbp")
    return found[0]


LBP_SCALES = [(8, 1), (16, 2), (24, 3)]


def test_lbp_is_registered_by_its_own_distribution(lbp_stage):
    assert lbp_stage.distribution == "tcp-lbp"
    assert lbp_stage.entry_point == "tcp_lbp.lbp:stage_specs"
    d = build(lbp_stage)
    assert d.dim == sum(p + 2 for p, _ in LBP_SCALES) == 54
    names = d.feature_names()
    assert names[0] == "lbp_p8_r1_u0" and names[9] == "lbp_p8_r1_nonuniform" and names[-1] == "lbp_p24_r3_nonuniform"


@pytest.mark.parametrize("value", [0, 1, 128, 255])
def test_lbp_of_a_constant_patch_is_all_in_the_all_ones_bin(lbp_stage, value):
    # every neighbour equals the centre (>=: bit set), so every pixel has the uniform pattern with P ones
    X = build(lbp_stage).transform(np.full((3, 40, 30), value, np.uint8))
    expected = np.concatenate([np.eye(p + 2)[p] for p, _ in LBP_SCALES])
    np.testing.assert_array_equal(X, np.broadcast_to(expected, X.shape))


def test_lbp_equals_a_direct_skimage_computation(lbp_stage):
    from skimage.feature import local_binary_pattern

    patches = make_patches(3, False)
    X = build(lbp_stage).transform(patches)
    for i, patch in enumerate(patches):
        blocks = []
        for p, r in LBP_SCALES:
            codes = local_binary_pattern(patch, p, r, method="uniform")[r:-r, r:-r]  # pixels whose circle is inside
            hist, _ = np.histogram(codes, bins=p + 2, range=(-0.5, p + 1.5))
            blocks.append(hist / codes.size)
        np.testing.assert_allclose(X[i], np.concatenate(blocks), rtol=0, atol=1e-15)
    # each scale's block is a distribution over its P + 2 codes
    starts = np.cumsum([0] + [p + 2 for p, _ in LBP_SCALES])
    for a, b in zip(starts[:-1], starts[1:]):
        np.testing.assert_allclose(X[:, a:b].sum(axis=1), 1.0, rtol=0, atol=1e-12)


def test_lbp_uniform_is_rotation_invariant(lbp_stage):
    # 'uniform' is the rotation-invariant riu2 code; a 90-degree turn maps every circle onto itself
    patches = make_patches(2, False)
    d = build(lbp_stage)
    turned = np.ascontiguousarray(np.rot90(patches, axes=(1, 2)))
    np.testing.assert_array_equal(d.transform(turned), d.transform(patches))
    nri = build(lbp_stage, method="nri_uniform")  # the non-invariant code sees the turn
    assert not np.array_equal(nri.transform(turned), nri.transform(patches))


def test_lbp_options_reach_hydra(lbp_stage):
    from hydra import compose, initialize_config_dir

    from tcp.cli import conf_dir

    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("train", overrides=["descriptor=lbp", "descriptor.points=[8,16]", "descriptor.radii=[1,2]"])
    d = plugins.instantiate(cfg.descriptor)
    assert d.points == (8, 16) and d.radii == (1.0, 2.0) and d.dim == 28


def test_lbp_rejects_bad_options_and_small_patches(lbp_stage):
    with pytest.raises(ValueError, match=r"(?s)'default'.*allowed values: \['uniform', 'nri_uniform'\]"):
        build(lbp_stage, method="default")
    with pytest.raises(ValueError, match="same, non-zero length"):
        build(lbp_stage, radii=[1.0, 2.0])
    with pytest.raises(ValueError, match="radius R must be"):
        build(lbp_stage, radii=[1.0, 0.0, 3.0])
    with pytest.raises(ValueError, match=r"at least 7 x 7 pixels.*got shape \(2, 6, 30\)"):
        build(lbp_stage).transform(np.zeros((2, 6, 30), np.uint8))
