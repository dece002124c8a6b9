"""The contract checks of tcp's stage kinds, one list per kind (:attr:`tcp.core.plugins.KindSpec.check`).

Each ``<kind>_checks(make)`` takes ``make``, a factory of fresh stages (``make(**config_overrides)``), and
returns ``[(check name, zero-argument check), ...]``; a check raises ``AssertionError`` saying what failed.
The contracts are the docstrings and Protocols of ``tcp.stages.<kind>`` (``tcp.gp.kernels.Kernel`` for
kernels). :func:`tcp.testing.check_stage` runs a stage's list, labelled with the stage.
"""

from __future__ import annotations

import math
import pickle
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from tcp.gp.predictive import Prediction
from tcp.stages.roi import RoiPatches
from tcp.stages.tnud import TnudResult, roi_pixels, tnud_labels
from tcp.testing.checks import Check, plain, raises
from tcp.testing.inputs import FS, camera, frame_1080p, make_patches, regression_problem, roi_polygons, segment

Make = Callable[..., Any]


def _checks(make: Make, *fns: Callable[[Make], None]) -> list[Check]:
    """``[(name, check)]`` of check functions taking ``make`` (the name: the function's, less its kind prefix)."""

    def bound(fn: Callable[[Make], None]) -> Callable[[], None]:
        return lambda: fn(make)

    return [(fn.__name__.partition("_check_")[2], bound(fn)) for fn in fns]


# ---- descriptor: (N, h, w) uint8 -> (N, d) float64 --------------------------------------------------


FIT_PATCHES = 6
"""The patches a descriptor is fitted on before a check (enough for a trainable stage's folds)."""


def fitted_descriptor(make: Make, patches: np.ndarray | None = None) -> Any:
    """A fresh descriptor, fitted on ``patches`` (default: :data:`FIT_PATCHES` textured ones of its colour;
    targets 0.1..1 where it is trainable); ``fit`` must return it."""
    d = make()
    patches = make_patches(FIT_PATCHES, d.colour) if patches is None else patches
    y = np.linspace(0.1, 1.0, len(patches)) if d.trainable else None
    assert d.fit(patches, y) is d, "fit must return the stage"
    return d


def _d_check_attributes(make: Make) -> None:
    d = make()
    assert isinstance(d.trainable, bool) and isinstance(d.colour, bool), "trainable and colour must be bool"
    assert isinstance(d.dim, int) and not isinstance(d.dim, bool) and d.dim >= 1, (
        f"dim must be an int >= 1, got {d.dim!r}"
    )
    assert isinstance(d.notes, Counter), f"notes must be a collections.Counter, got {type(d.notes).__name__}"
    if not d.trainable:  # a trainable stage may only know its names once fitted
        names = d.feature_names()
        assert len(names) == d.dim and all(isinstance(n, str) and n for n in names), "dim non-empty feature names"
        assert len(set(names)) == d.dim, "feature names must be unique"


def _d_check_transform_shape_dtype(make: Make) -> None:
    patches = make_patches(6, make().colour)
    d = fitted_descriptor(make)
    X = d.transform(patches)
    assert isinstance(X, np.ndarray) and X.dtype == np.float64, (
        f"transform must return a float64 ndarray, got {type(X).__name__}"
    )
    assert X.shape == (6, d.dim), f"transform of 6 patches gave shape {X.shape}, expected (6, {d.dim})"
    assert np.all(np.isfinite(X)), "transform gave non-finite features"
    assert len(d.feature_names()) == d.dim, "feature_names() must give dim names"
    assert not np.all(X == X[0]), "six different textures gave six identical feature vectors"


def _d_check_empty_batch(make: Make) -> None:
    patches = make_patches(4, make().colour)
    d = fitted_descriptor(make)
    X = d.transform(patches[:0])
    assert X.shape == (0, d.dim) and X.dtype == np.float64, (
        f"no patches gave {X.shape} {X.dtype}, expected (0, {d.dim}) float64"
    )


def _d_check_is_deterministic(make: Make) -> None:
    patches = make_patches(5, make().colour)
    a, b = fitted_descriptor(make), fitted_descriptor(make)
    Xa = a.transform(patches)
    np.testing.assert_array_equal(Xa, b.transform(patches), err_msg="two stages of one config disagree")
    np.testing.assert_array_equal(Xa, a.transform(patches), err_msg="a second transform disagrees")


def _d_check_rows_do_not_depend_on_the_batch(make: Make) -> None:
    # the feature cache and the workers transform in chunks: a patch's row must not depend on its batch
    # (a tolerance, not equality, so a float32 network may batch its convolutions differently)
    patches = make_patches(5, make().colour)
    d = fitted_descriptor(make)
    parts = np.concatenate([d.transform(patches[:2]), d.transform(patches[2:])])
    np.testing.assert_allclose(parts, d.transform(patches), rtol=1e-5, atol=1e-7, err_msg="rows depend on the batch")


def _d_check_rejects_the_wrong_dtype(make: Make) -> None:
    patches = make_patches(3, make().colour)
    d = fitted_descriptor(make)
    e = raises(ValueError, r"(?s)uint8.*float32|float32.*uint8", d.transform, patches.astype(np.float32))
    assert "shape" in str(e), f"say the expected shape too: {e}"


def _d_check_rejects_the_wrong_shape(make: Make) -> None:
    colour = make().colour
    patches = make_patches(3, colour)
    d = fitted_descriptor(make)
    expected = r"\(N, h, w, 3\)" if colour else r"\(N, h, w\)"
    raises(ValueError, expected, d.transform, patches[0])  # one patch without the batch axis
    wrong_channels = patches[..., 0] if colour else make_patches(3, True)  # gray for RGB and vice versa
    raises(ValueError, expected, d.transform, wrong_channels)


def _d_check_fitted_stage_survives_pickle(make: Make) -> None:
    patches = make_patches(4, make().colour)
    d = fitted_descriptor(make)
    np.testing.assert_array_equal(
        pickle.loads(pickle.dumps(d)).transform(patches),
        d.transform(patches),
        err_msg="the unpickled fitted stage transforms differently",
    )


def _d_check_trainable_state_round_trip(make: Make) -> None:
    """A trainable stage: before fit, transform refuses; after, its state (plain arrays) restores into a
    fresh stage of the same config, which then transforms identically; its fit report and version."""
    if not make().trainable:
        return
    patches = make_patches(6, make().colour)
    fresh = make()
    assert fresh.fitted is False, "a fresh trainable stage must say fitted = False"
    raises(Exception, r"(?i)fit", fresh.transform, patches)
    d = fitted_descriptor(make)
    assert d.fitted is True, "fitted must be True after fit"
    assert isinstance(d.fit_info, dict) and isinstance(d.version, str), "fit_info must be a dict and version a str"
    state = d.state_arrays()
    assert isinstance(state, dict) and all(isinstance(k, str) for k in state), "state_arrays() must be a dict by name"
    bad = [k for k, v in state.items() if np.asarray(v).dtype.hasobject]
    assert not bad, f"state arrays {bad} are object arrays (a model file saves them without pickle)"
    again = make()
    assert again.load_state({k: np.asarray(v) for k, v in state.items()}) is again, "load_state must return the stage"
    assert again.fitted is True, "fitted must be True after load_state"
    np.testing.assert_array_equal(
        again.transform(patches), d.transform(patches), err_msg="the restored state transforms differently"
    )


def _d_check_trainable_fit_transform_training(make: Make) -> None:
    if not make().trainable:
        return
    patches = make_patches(6, make().colour)
    y = np.linspace(0.1, 1.0, 6)
    groups = np.repeat(np.array(["a", "b", "c"], dtype=object), 2)
    d = make()
    X = d.fit_transform_training(patches, y, groups=groups, progress=False)
    X = np.asarray(X)
    assert X.shape == (6, d.dim) and X.dtype == np.float64, f"fit_transform_training gave {X.shape} {X.dtype}"
    assert np.all(np.isfinite(X)) and d.fitted, "fit_transform_training must fit the stage and give finite features"


def descriptor_checks(make: Make) -> list[Check]:
    """The ``descriptor`` contract (:mod:`tcp.stages.descriptor`); trainable stages also their fitted state."""
    return _checks(
        make,
        _d_check_attributes,
        _d_check_transform_shape_dtype,
        _d_check_empty_batch,
        _d_check_is_deterministic,
        _d_check_rows_do_not_depend_on_the_batch,
        _d_check_rejects_the_wrong_dtype,
        _d_check_rejects_the_wrong_shape,
        _d_check_fitted_stage_survives_pickle,
        _d_check_trainable_state_round_trip,
        _d_check_trainable_fit_transform_training,
    )


# ---- roi: image + calibration -> two rectified patches (+ polygons) ----------------------------------


def _r_check_geometry(make: Make) -> None:
    cal, robot = camera()
    roi = make()
    z_near, z_far = roi.ground_interval(cal)
    assert math.isfinite(z_near) and math.isfinite(z_far) and 0 < z_near < z_far, f"ground interval {(z_near, z_far)}"
    poly = roi.polygons(cal, robot)
    assert poly.shape == (2, 4, 2) and poly.dtype == np.float64 and np.all(np.isfinite(poly)), (
        "polygons: (2, 4, 2) float64"
    )
    left, right = poly
    assert left[:, 0].mean() < right[:, 0].mean(), "left ROI first"
    for p in poly:  # near-left, near-right, far-right, far-left: the near edge is lower in the image
        assert p[0, 0] < p[1, 0] and p[3, 0] < p[2, 0], "corners: near-left, near-right, far-right, far-left"
        assert min(p[0, 1], p[1, 1]) > max(p[2, 1], p[3, 1]), "the near edge must be lower in the image"


def _r_check_extract_shape_dtype(make: Make) -> None:
    cal, robot = camera()
    roi = make()
    out = roi.extract(frame_1080p(), cal, robot)
    assert isinstance(out, RoiPatches), f"extract must return RoiPatches, got {type(out).__name__}"
    p = out.patches
    assert p.dtype == np.uint8 and p.shape[0] == 2 and p.shape[1] >= 1 and p.shape[2] >= 1, (
        f"patches {p.shape} {p.dtype}"
    )
    assert p.ndim == (4 if roi.colour else 3) and (not roi.colour or p.shape[3] == 3), (
        f"patches {p.shape}, colour={roi.colour}"
    )
    np.testing.assert_array_equal(out.polygons, roi.polygons(cal, robot), err_msg="extract's polygons differ")
    assert not np.all(p == p.flat[0]), "a textured frame gave constant patches"


def _r_check_constant_image_gives_constant_patches(make: Make) -> None:
    out = make().extract(np.full((1080, 1920, 3), 77, np.uint8), *camera())
    assert np.all(out.patches == 77), "a constant image must give constant patches"


def _r_check_is_deterministic(make: Make) -> None:
    frame = frame_1080p()
    a, b = make().extract(frame, *camera()), make().extract(frame, *camera())
    np.testing.assert_array_equal(a.patches, b.patches)
    np.testing.assert_array_equal(a.polygons, b.polygons)


def _r_check_rejects_bad_images(make: Make) -> None:
    cal, robot = camera()
    roi, frame = make(), frame_1080p()
    raises(ValueError, "uint8", roi.extract, frame.astype(np.float32), cal, robot)
    raises(ValueError, r"\(H, W, 3\)", roi.extract, frame[..., 0], cal, robot)
    raises(ValueError, r"(?s)640.*1920|1920.*640", roi.extract, frame[:480, :640], cal, robot)


def roi_checks(make: Make) -> list[Check]:
    """The ``roi`` contract (:mod:`tcp.stages.roi`) on the thesis camera's 1080p frame."""
    return _checks(
        make,
        _r_check_geometry,
        _r_check_extract_shape_dtype,
        _r_check_constant_image_gives_constant_patches,
        _r_check_is_deterministic,
        _r_check_rejects_bad_images,
    )


def check_roi_feeds_descriptor(roi_make: Make, descriptor_make: Make, roi_takes_colour: bool) -> bool:
    """The patches of an ROI stage feed a descriptor: ``(2, dim)`` finite features. ``roi_takes_colour``: the
    ROI config has a ``colour`` option (set to the descriptor's). False where the ROI cannot give the patches
    the descriptor wants (nothing checked), else True."""
    d = descriptor_make()
    roi = roi_make(colour=d.colour) if roi_takes_colour else roi_make()
    if roi.colour != d.colour:
        return False
    patches = roi.extract(frame_1080p(), *camera()).patches
    if d.trainable:
        d.fit(np.concatenate([patches] * 3), np.linspace(0, 1, 6))
    X = d.transform(patches)
    assert X.shape == (2, d.dim) and np.all(np.isfinite(X)), f"the ROI's patches gave features {X.shape}"
    return True


# ---- tnud: image + two ROI polygons -> TnudResult --------------------------------------------------


def _t_check_attributes(make: Make) -> None:
    t = make()
    assert isinstance(t.enabled, bool), "enabled must be a bool"
    assert isinstance(float(t.cd_gate), float) and isinstance(float(t.pixel_gate), float), "the gates must be numbers"
    assert t.scope in ("frame", "roi"), f"scope {t.scope!r} is neither 'frame' nor 'roi'"
    assert isinstance(t.label_fields, tuple) and all(isinstance(f, str) for f in t.label_fields), (
        "label_fields: str tuple"
    )


def _t_check_result_shapes_dtypes(make: Make) -> None:
    t, frame, polygons = make(), frame_1080p(), roi_polygons()
    r = t(frame, polygons)
    assert isinstance(r, TnudResult), f"a tnud stage returns a TnudResult, got {type(r).__name__}"
    assert r.top_cd.ndim == 2 and r.top_cd.shape[0] == 2 and r.top_cd.shape[1] >= 1, f"top_cd {r.top_cd.shape}"
    assert r.top_cd.dtype == np.float32, f"top_cd must be float32, got {r.top_cd.dtype}"
    assert np.all(np.diff(r.top_cd, axis=1) <= 0), "top_cd must be descending per ROI"
    assert not np.any(np.isnan(r.top_cd)), "top_cd holds NaN"
    assert r.roi_pixels.shape == (2,) and r.roi_pixels.dtype == np.int64, (
        f"roi_pixels {r.roi_pixels.shape} {r.roi_pixels.dtype}"
    )
    np.testing.assert_array_equal(r.roi_pixels, roi_pixels(polygons, frame.shape[:2]), err_msg="roi_pixels")
    label = t.label(r)
    assert label.shape == (2,) and label.dtype == bool, f"label gave {label.shape} {label.dtype}, expected (2,) bool"
    # the stored values reproduce the stage's own decision (what a CD-gate sweep relies on)
    np.testing.assert_array_equal(
        label,
        tnud_labels(r.top_cd[None], r.roi_pixels[None], t.cd_gate, t.pixel_gate, t.scope)[0],
        err_msg="label() differs from tnud_labels of the stored values",
    )


def _t_check_is_deterministic(make: Make) -> None:
    frame, polygons = frame_1080p(), roi_polygons()
    a, b = make()(frame, polygons), make()(frame, polygons)
    np.testing.assert_array_equal(a.top_cd, b.top_cd)
    np.testing.assert_array_equal(a.roi_pixels, b.roi_pixels)


def _t_check_rejects_bad_input(make: Make) -> None:
    t, frame, polygons = make(), frame_1080p(), roi_polygons()
    raises(ValueError, "uint8", t, frame.astype(np.float32), polygons)
    raises(ValueError, r"\(H, W, 3\)", t, frame[..., 0], polygons)
    raises(ValueError, r"\(2, 4, 2\)", t, frame, polygons[0])


def tnud_checks(make: Make) -> list[Check]:
    """The ``tnud`` contract (:mod:`tcp.stages.tnud`) on a 1080p frame and the thesis's ROI polygons."""
    return _checks(
        make, _t_check_attributes, _t_check_result_shapes_dtypes, _t_check_is_deterministic, _t_check_rejects_bad_input
    )


# ---- motion: segment (K,) float64 g, fs Hz -> one finite float ---------------------------------------


def _m_check_returns_a_finite_float(make: Make) -> None:
    m, seg = make(), segment()
    assert isinstance(m.unit, str) and m.unit, "unit must be a non-empty string"
    before = seg.copy()
    v = m(seg, FS)
    assert isinstance(v, float) and math.isfinite(v), f"a motion stage returns one finite float, got {v!r}"
    np.testing.assert_array_equal(seg, before, err_msg="the stage modified its input")


def _m_check_is_deterministic(make: Make) -> None:
    assert make()(segment(), FS) == make()(segment(), FS), "two stages of one config disagree"


def _m_check_rejects_bad_segments(make: Make) -> None:
    m, seg = make(), segment()
    raises(ValueError, r"(?i)empty|shape", m, np.zeros(0), FS)
    raises(ValueError, r"(?i)1-D|shape", m, np.stack([seg, seg]), FS)
    bad = seg.copy()
    bad[5] = np.nan
    raises(ValueError, r"(?i)finite|nan", m, bad, FS)


def motion_checks(make: Make) -> list[Check]:
    """The ``motion`` contract (:mod:`tcp.stages.motion`) on a 128-sample segment at 100 Hz."""
    return _checks(make, _m_check_returns_a_finite_float, _m_check_is_deterministic, _m_check_rejects_bad_segments)


# ---- regressor: fit(X, y) / predict(X) -> Prediction ------------------------------------------------

_PREDICTION_ARRAYS = ("mean", "std_f", "std_y")


def _arrays(pred: Prediction) -> dict[str, np.ndarray]:
    return {"mean": pred.mean, "std_f": pred.std_f, "std_y": pred.std_y}


def check_prediction(pred: object, m: int) -> None:
    """A regressor's prediction of ``m`` points: a :class:`~tcp.gp.predictive.Prediction` whose ``mean``,
    ``std_f`` and ``std_y`` are finite ``(m,)`` float64, ``0 <= std_f <= std_y``."""
    assert isinstance(pred, Prediction), (
        f"predict must return a tcp.gp.predictive.Prediction, got {type(pred).__name__}"
    )
    for name, a in _arrays(pred).items():
        assert isinstance(a, np.ndarray) and a.shape == (m,) and a.dtype == np.float64, (
            f"{name}: expected ({m},) float64"
        )
        assert np.all(np.isfinite(a)), f"{name} is not finite"
    assert np.all(pred.std_f >= 0) and np.all(pred.std_y >= pred.std_f), "expected 0 <= std_f <= std_y"


def _g_check_fit_predict(make: Make) -> None:
    X, y, X_new = regression_problem()
    reg = make()
    assert reg.fit(X, y) is reg, "fit must return the stage"
    check_prediction(reg.predict(X_new), 7)
    fit_rmse = np.sqrt(np.mean((reg.predict(X).mean - y) ** 2))
    assert fit_rmse < y.std(), "the fit explains none of a smooth target"
    info = reg.info()
    assert isinstance(info, dict) and all(
        isinstance(k, str) and isinstance(v, (bool, int, float, str)) for k, v in info.items()
    ), "info() must be a dict of scalars by name"


def _g_check_is_deterministic(make: Make) -> None:
    X, y, X_new = regression_problem()
    a, b = make().fit(X, y).predict(X_new), make().fit(X, y).predict(X_new)
    for (name, va), vb in zip(_arrays(a).items(), _arrays(b).values()):
        np.testing.assert_array_equal(va, vb, err_msg=f"{name}: two fits of one config disagree")


def _g_check_state_round_trip(make: Make) -> None:
    X, y, X_new = regression_problem()
    reg = make().fit(X, y)
    state = reg.get_state()
    assert isinstance(state, dict) and plain(state), "get_state must hold plain values and numpy arrays only"
    again = type(reg).from_state(state)
    for (name, va), vb in zip(_arrays(reg.predict(X_new)).items(), _arrays(again.predict(X_new)).values()):
        np.testing.assert_allclose(vb, va, rtol=1e-10, atol=1e-12, err_msg=f"{name} after from_state(get_state())")


def _g_check_rejects_bad_input(make: Make) -> None:
    X, y, X_new = regression_problem()
    reg = make()
    bad = X.copy()
    bad[4, 1] = np.nan
    raises(ValueError, r"(?i)finite", reg.fit, bad, y)
    bad_y = y.copy()
    bad_y[2] = np.inf
    raises(ValueError, r"(?i)finite", reg.fit, X, bad_y)
    raises(ValueError, r"\(30,\)", reg.fit, X, y[:-1])
    raises(ValueError, r"(?i)2-D|shape", reg.fit, X[:, 0], y)
    raises(ValueError, None, reg.fit, X[:0], y[:0])  # no samples
    reg.fit(X, y)
    raises(ValueError, "features", reg.predict, X_new[:, :2])


def regressor_checks(make: Make) -> list[Check]:
    """The ``regressor`` contract (:mod:`tcp.stages.regressor`) on a smooth 30-sample problem."""
    return _checks(
        make, _g_check_fit_predict, _g_check_is_deterministic, _g_check_state_round_trip, _g_check_rejects_bad_input
    )


def check_regressor_takes_kernel(make_with_kernel: Callable[[], Any], kernel_class_name: str) -> None:
    """A regressor built with a kernel option (``make_with_kernel()``) fits, predicts, and uses that kernel."""
    X, y, X_new = regression_problem()
    reg = make_with_kernel().fit(X, y)
    check_prediction(reg.predict(X_new), 7)
    assert type(reg.kernel).__name__ == kernel_class_name, f"the regressor's kernel is {type(reg.kernel).__name__}"


# ---- kernel: build(d) -> a GPyTorch kernel ----------------------------------------------------------


def _gram(kernel: Any, X: np.ndarray) -> np.ndarray:
    import torch  # deferred: torch is heavy to import, and only the kernel checks need it

    k = kernel.build(X.shape[1])
    with torch.no_grad():
        return np.asarray(k(torch.as_tensor(X, dtype=torch.float64)).to_dense().numpy())


def _k_check_builds_a_psd_float64_covariance(make: Make) -> None:
    import gpytorch  # deferred: GPyTorch is heavy to import, and only the kernel checks need it

    X = regression_problem()[0][:8]
    k = make()
    assert isinstance(k.name, str), "name must be a str"
    assert isinstance(k.build(3), gpytorch.kernels.Kernel), "build(d) must return a gpytorch.kernels.Kernel"
    K = _gram(k, X)
    assert K.shape == (8, 8) and K.dtype == np.float64, (
        f"the Gram matrix is {K.shape} {K.dtype}, expected (8, 8) float64"
    )
    np.testing.assert_allclose(K, K.T, rtol=0, atol=1e-12, err_msg="the Gram matrix is not symmetric")
    assert np.all(np.diag(K) > 0) and np.linalg.eigvalsh(K).min() > -1e-9, (
        "the Gram matrix is not positive semi-definite"
    )


def _k_check_is_deterministic_and_rebuilds_from_its_config(make: Make) -> None:
    X = regression_problem()[0][:8]
    k = make()
    K = _gram(k, X)
    np.testing.assert_array_equal(K, _gram(make(), X), err_msg="two kernels of one config disagree")
    config = k.get_config()  # what a saved model stores to rebuild the kernel
    assert plain(config), "get_config() must hold plain values"
    np.testing.assert_array_equal(K, _gram(type(k)(**config), X), err_msg="type(k)(**k.get_config()) differs")


def _k_check_rejects_no_features(make: Make) -> None:
    raises(ValueError, ">= 1", make().build, 0)


def kernel_checks(make: Make) -> list[Check]:
    """The ``kernel`` contract (:class:`tcp.gp.kernels.Kernel`) on eight 3-feature points."""
    return _checks(
        make,
        _k_check_builds_a_psd_float64_covariance,
        _k_check_is_deterministic_and_rebuilds_from_its_config,
        _k_check_rejects_no_features,
    )
