"""The CNN descriptor plugin (plugins/cnn, issue 6): a trainable descriptor fitted on the training split
only, deterministic under its seed, its state carried in model.npz, and features that learn the target.

The contract suite (tests/test_stage_contract.py) covers it as every descriptor; these tests check what
is special about a trainable stage, on small synthetic patches (seconds), plus one short `tcp train`.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from omegaconf import OmegaConf

from tcp.core import plugins
from tcp.data.samples import Samples
from tcp.data.trained import descriptor_features, fit_descriptor, train_membership_hash, trained_features
from tcp.core.errors import ConfigError
from tcp.gp.exact import ExactGPRegressor
from tcp.gp.kernels import RbfKernel
from tcp.model.gated import GatedModel

tcp_cnn = pytest.importorskip("tcp_cnn", reason="the CNN plugin is not installed (pip install -e plugins/cnn)")
from tcp_cnn import Cnn, CnnConfig, NotFittedError, cross_fit_folds, downsample_patches, validation_mask  # noqa: E402

pytestmark = pytest.mark.slow  # CNN descriptors trained (and one tcp train run with them)

SHAPE = (48, 32)  # small and not square
# a small, fast network for the unit tests (the defaults are sized for 250 x 100 ROI patches)
FAST = dict(dim=8, channels=[8, 16], downsample=2, max_epochs=25, patience=25, batch_size=32, lr=5e-3, threads=1)


def texture_patches(n, seed=0, shape=SHAPE):
    """Patches whose texture contrast (noise std, 4..60 gray levels) sets the target: y = 0.2 + std / 40.

    The mean brightness is random and carries no information, so only texture can predict y.
    """
    rng = np.random.default_rng(seed)
    std = rng.uniform(4, 60, n)
    mean = rng.uniform(90, 160, n)
    noise = rng.normal(size=(n, *shape))
    patches = np.clip(mean[:, None, None] + std[:, None, None] * noise, 0, 255).astype(np.uint8)
    return patches, 0.2 + std / 40.0


def make_samples(patches, y):
    """Samples of frames with two ROIs each (rows 2k and 2k + 1 share frame k and its target)."""
    n = len(y)
    frame = np.arange(n) // 2
    return Samples(
        X=np.full((n, 8), np.nan),
        y=np.asarray(y, float),
        run=np.array(["r"] * n, dtype=object),
        frame_id=frame,
        side=np.tile([0, 1], n // 2),
        s=frame * 0.5,
        top_cd=np.zeros((n, 2, 1), np.float32),
        roi_pixels=np.full((n, 2), 100),
        truth_artifact=np.zeros(n, bool),
        truth_terrain=np.array([""] * n, dtype=object),
        has_truth=False,
        feature_names=[],
        patches=patches,
    )


@pytest.fixture(scope="module")
def data():
    patches, y = texture_patches(120)
    y[1::2] = y[::2]  # both ROIs of a frame share a target
    return patches, y


@pytest.fixture(scope="module")
def fitted(data):
    patches, y = data
    return Cnn(**FAST).fit(patches, y)


# ---- shapes, dtypes, names ------------------------------------------------------------------------


def test_transform_shapes_dtypes_and_range(fitted, data):
    patches, _ = data
    X = fitted.transform(patches[:7])
    assert X.shape == (7, 8) and X.dtype == np.float64
    assert np.all(np.abs(X) < 1), "the embedding is a tanh: values in (-1, 1)"
    assert fitted.transform(patches[:0]).shape == (0, 8)
    assert fitted.feature_names() == [f"cnn_{i}" for i in range(8)]
    info = fitted.fit_info
    assert info["n_patches"] == 120 and info["n_fit"] + info["n_val"] == 120
    assert info["n_val"] == 18, "15% of the 60 frames (both rows of a frame) held out"
    assert 1 <= info["best_epoch"] <= info["epochs"] <= 25 and info["fit_time_s"] > 0
    assert len(info["train_loss"]) == info["epochs"] and len(info["val_loss"]) == info["epochs"]
    assert info["target"] == "log"


def test_downsample_is_an_area_average():
    p = np.arange(2 * 4 * 6, dtype=np.uint8).reshape(2, 4, 6)
    x = downsample_patches(p, 2)
    assert x.shape == (2, 1, 2, 3) and x.dtype == np.float32
    np.testing.assert_allclose(x[0, 0, 0, 0], (0 + 1 + 6 + 7) / 4 / 255)
    rgb = np.stack([p, p // 2, 255 - p], axis=-1)
    xr = downsample_patches(rgb, 2)
    assert xr.shape == (2, 3, 2, 3)
    np.testing.assert_allclose(xr[:, 0], x[:, 0])
    assert downsample_patches(np.zeros((1, 5, 7), np.uint8), 2).shape == (1, 1, 2, 3)  # the odd row/column dropped


def test_validation_split_keeps_frames_together():
    groups = np.repeat(np.arange(40), 2).astype(str)
    val = validation_mask(80, groups, 0.25, seed=3)
    assert val.sum() == 20
    assert np.all(val[::2] == val[1::2]), "both ROIs of a frame on one side"
    np.testing.assert_array_equal(val, validation_mask(80, groups, 0.25, seed=3))
    assert not np.array_equal(val, validation_mask(80, groups, 0.25, seed=4))
    assert not validation_mask(8, None, 0.25).any(), "too few frames to hold any out: no early stopping"


# ---- determinism ----------------------------------------------------------------------------------


def test_two_fits_under_one_seed_are_identical(fitted, data):
    patches, y = data
    again = Cnn(**FAST).fit(patches, y)
    np.testing.assert_array_equal(again.transform(patches), fitted.transform(patches))
    assert again.fit_info["train_loss"] == fitted.fit_info["train_loss"]
    other = Cnn(**{**FAST, "seed": 1}).fit(patches, y)
    assert np.max(np.abs(other.transform(patches) - fitted.transform(patches))) > 1e-3, "the seed changes the fit"


def test_fit_leaves_torch_global_state_alone(data):
    import torch

    patches, y = data
    torch.manual_seed(123)
    expected = torch.rand(3)
    threads, det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.manual_seed(123)
    Cnn(**{**FAST, "max_epochs": 2}).fit(patches[:20], y[:20])
    torch.testing.assert_close(torch.rand(3), expected)  # the global RNG stream is untouched
    assert torch.get_num_threads() == threads and torch.are_deterministic_algorithms_enabled() == det


# ---- fitted on the training split only -----------------------------------------------------------


def test_features_depend_on_the_training_targets_only(data):
    patches, y = data
    train = np.ones(len(y), bool)
    train[-20:] = False  # the last 10 frames are the test split
    base, info = trained_features(make_samples(patches, y), Cnn(**FAST), train)
    assert info["cache"] == "off" and info["fit"]["n_patches"] == 100
    assert np.all(np.isfinite(base.X)) and base.X.shape == (120, 8) and base.feature_names[0] == "cnn_0"

    y_test_changed = y.copy()
    y_test_changed[~train] = 10.0 * y[~train] + 3.0
    other, _ = trained_features(make_samples(patches, y_test_changed), Cnn(**FAST), train)
    np.testing.assert_array_equal(other.X, base.X)

    y_train_changed = y.copy()
    y_train_changed[:40] = y[:40][::-1]
    changed, _ = trained_features(make_samples(patches, y_train_changed), Cnn(**FAST), train)
    assert np.max(np.abs(changed.X - base.X)) > 1e-3


def test_fit_descriptor_combined_samples_use_both_rois():
    patches, y = texture_patches(40, seed=5)
    per_frame = patches.reshape(20, 2, *SHAPE)  # pairing.combine=concat|max: one sample per frame
    s = make_samples(per_frame, y[::2])
    s = Samples(**{**s.__dict__, "side": np.full(20, -1), "X": np.full((20, 16), np.nan)})
    d = fit_descriptor(Cnn(**{**FAST, "max_epochs": 3}), s, np.ones(20, bool), combine="concat")
    assert d.fit_info["n_patches"] == 40
    Xc = descriptor_features(d, s.patches, "concat")
    Xm = descriptor_features(d, s.patches, "max")
    per_roi = d.transform(patches)
    np.testing.assert_allclose(Xc, per_roi.reshape(20, 16), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(Xm, per_roi.reshape(20, 2, 8).max(axis=1), rtol=1e-5, atol=1e-6)


def test_trained_feature_cache_hits_and_keys_on_the_training_rows(data, tmp_path, monkeypatch):
    monkeypatch.setenv("TCP_CACHE_DIR", str(tmp_path))
    patches, y = data
    samples = make_samples(patches, y)
    train = np.arange(120) < 100
    first, info = trained_features(samples, Cnn(**FAST), train, key="k1")
    assert info["cache"] == "miss"
    files = list((tmp_path / "trained").iterdir())
    assert [f.name for f in files] == ["k1.npz"], "one file, no temporary left behind"
    fresh = Cnn(**FAST)
    second, info2 = trained_features(samples, fresh, train, key="k1")
    assert info2["cache"] == "hit" and info2["fit"]["epochs"] == info["fit"]["epochs"]
    np.testing.assert_array_equal(second.X, first.X)
    assert fresh.fitted, "a hit restores the fitted state (model.npz needs it)"
    np.testing.assert_allclose(fresh.transform(patches[:4]), first.X[:4], rtol=1e-5, atol=1e-6)
    # a truncated entry (an interrupted writer, a full disk) is refitted and replaced, not trusted
    files[0].write_bytes(files[0].read_bytes()[:100])
    with pytest.warns(UserWarning, match="unusable"):
        third, info3 = trained_features(samples, Cnn(**FAST), train, key="k1")
    assert info3["cache"] == "miss"
    np.testing.assert_array_equal(third.X, first.X)
    # the membership hash changes with the rows and with their targets
    h = train_membership_hash(samples, train)
    assert h != train_membership_hash(samples, np.arange(120) >= 20)
    y2 = y.copy()
    y2[0] += 1
    assert h != train_membership_hash(make_samples(patches, y2), train)
    y2 = y.copy()
    y2[110] += 1  # a test row
    assert h == train_membership_hash(make_samples(patches, y2), train)


# ---- state: weights as named arrays, model.npz round trip ------------------------------------------


def test_state_round_trip(fitted, data):
    patches, _ = data
    arrays = fitted.state_arrays()
    assert all(isinstance(v, np.ndarray) and not v.dtype.hasobject for v in arrays.values())
    weights = {k: v for k, v in arrays.items() if k.startswith("net/") and "num_batches" not in k}
    assert weights and all(v.dtype == np.float32 for v in weights.values())
    assert "net/embed.weight" in arrays and arrays["net/embed.weight"].shape == (8, 2 * 16)
    restored = Cnn(**FAST).load_state(arrays)
    np.testing.assert_array_equal(restored.transform(patches), fitted.transform(patches))
    np.testing.assert_array_equal(restored.predict_target(patches[:5]), fitted.predict_target(patches[:5]))


def test_model_npz_carries_the_descriptor(fitted, data, tmp_path):
    patches, y = data
    X = fitted.transform(patches)
    model = GatedModel(lambda: ExactGPRegressor(kernel=RbfKernel(), max_iter=30), min_class_samples=10)
    model.fit(X, y, np.zeros(len(y), bool))
    config = OmegaConf.to_container(OmegaConf.structured(CnnConfig(**FAST)))
    model.attach_descriptor(fitted, config)
    path = model.save(tmp_path / "model.npz", meta={"stages": {"descriptor": config}})
    with np.load(path, allow_pickle=False) as z:
        assert "descriptor/arrays/net/embed.weight" in z.files
    loaded = GatedModel.load(path)
    assert loaded.descriptor_state["config"] == config and loaded.descriptor_state["class"] == "tcp_cnn.cnn.Cnn"
    assert loaded.descriptor_state["fit_info"]["epochs"] == fitted.fit_info["epochs"]
    # what `tcp predict` does: build the stage from the saved config, restore its weights
    stage = loaded.restore_descriptor(plugins.instantiate(OmegaConf.create(loaded.meta["stages"]["descriptor"])))
    np.testing.assert_array_equal(stage.transform(patches[:9]), X[:9])
    np.testing.assert_array_equal(
        loaded.predict_pooled(stage.transform(patches[:9])).mean, model.predict_pooled(X[:9]).mean
    )


def test_load_state_refuses_a_state_of_another_config(fitted):
    arrays = fitted.state_arrays()
    with pytest.raises(ValueError, match=r"net/embed.weight has shape \(8, 32\).*builds \(4, 32\)"):
        Cnn(**{**FAST, "dim": 4}).load_state(arrays)
    with pytest.raises(ValueError, match="missing .*unexpected"):
        Cnn(**{**FAST, "channels": [8, 16, 16]}).load_state(arrays)
    with pytest.raises(ValueError, match="format 'tcp_cnn/1'"):
        Cnn(**FAST).load_state({k: v for k, v in arrays.items() if k != "format"})


# ---- it learns ------------------------------------------------------------------------------------


def rmse(a, b):
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def test_features_learn_a_texture_target():
    """y is a function of the patch's contrast only; a linear fit and the GP on the CNN features must beat
    the constant predictor (the training mean) on held-out patches by a clear margin."""
    p_train, y_train = texture_patches(240, seed=1)
    p_test, y_test = texture_patches(80, seed=2)
    d = Cnn(**{**FAST, "max_epochs": 30, "patience": 8}).fit(p_train, y_train)
    X_train, X_test = d.transform(p_train), d.transform(p_test)
    baseline = rmse(np.full_like(y_test, y_train.mean()), y_test)
    A = np.c_[X_train, np.ones(len(X_train))]
    coef, *_ = np.linalg.lstsq(A, y_train, rcond=None)
    linear = rmse(np.c_[X_test, np.ones(len(X_test))] @ coef, y_test)
    gp = ExactGPRegressor(kernel=RbfKernel(), max_iter=50).fit(X_train, y_train)
    gp_rmse = rmse(gp.predict(X_test).mean, y_test)
    net = rmse(d.predict_target(p_test), y_test)
    assert linear < 0.35 * baseline, (linear, baseline)
    assert gp_rmse < 0.35 * baseline, (gp_rmse, baseline)
    # the network itself learned it (one epoch gives about 0.65 of the baseline here) ...
    assert net < 0.35 * baseline, (net, baseline)
    # ... from the targets: trained on shuffled targets, it predicts no better than the constant
    shuffled = Cnn(**{**FAST, "max_epochs": 30, "patience": 8}).fit(
        p_train, np.random.default_rng(0).permutation(y_train)
    )
    assert rmse(shuffled.predict_target(p_test), y_test) > 0.8 * baseline


def test_gaussian_nll_and_colour_variants_fit():
    patches, y = texture_patches(60, seed=3)
    d = Cnn(**{**FAST, "loss": "gaussian_nll", "max_epochs": 3}).fit(patches, y)
    assert d.state_arrays()["net/head.weight"].shape == (2, 8)
    rgb = np.stack([patches, patches, patches // 2], axis=-1)
    c = Cnn(**{**FAST, "colour": True, "max_epochs": 3}).fit(rgb, y)
    assert c.transform(rgb[:3]).shape == (3, 8)
    assert c.state_arrays()["input_mean"].shape == (3,)
    lin = Cnn(**{**FAST, "max_epochs": 2}).fit(patches, y - 1.0)  # target=auto: y <= 0 allowed, no log
    assert lin.fit_info["target"] == "linear"


# ---- bad input ------------------------------------------------------------------------------------


def test_transform_before_fit_says_what_to_do(data):
    patches, _ = data
    with pytest.raises(NotFittedError, match=r"not fitted; call fit\(patches, y\).*load_state"):
        Cnn(**FAST).transform(patches)
    with pytest.raises(NotFittedError, match="not fitted"):
        Cnn(**FAST).state_arrays()


def test_bad_patches_and_targets(fitted, data):
    patches, y = data
    with pytest.raises(
        ValueError, match=r"shape \(N, h, w\) and dtype uint8, got shape \(120, 48, 32\) and dtype float32"
    ):
        fitted.transform(patches.astype(np.float32))
    with pytest.raises(ValueError, match=r"\(N, h, w\)"):
        fitted.transform(patches[0])
    with pytest.raises(
        ValueError,
        match=r"expects patches of shape \(N, 48, 32\) \(the size it was fitted on\), got shape \(2, 40, 32\)",
    ):
        fitted.transform(patches[:2, :40])
    with pytest.raises(ValueError, match=r"RGB patches of shape \(N, h, w, 3\)"):
        Cnn(**{**FAST, "colour": True}).fit(patches, y)
    with pytest.raises(ValueError, match=r"targets y of shape \(120,\)"):
        Cnn(**FAST).fit(patches, y[:-1])
    with pytest.raises(ValueError, match="at least 8 x 8 pixels"):
        Cnn(**FAST).fit(patches[:, :6], y)
    with pytest.raises(ValueError, match=r"target=log expects targets y > 0.*descriptor.target=linear"):
        Cnn(**{**FAST, "target": "log"}).fit(patches, y - 1.0)
    with pytest.raises(ValueError, match="constant"):
        Cnn(**FAST).fit(patches, np.ones(len(y)))
    bad = y.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        Cnn(**FAST).fit(patches, bad)


@pytest.mark.parametrize(
    "option, value, match",
    [
        ("loss", "l1", r"descriptor.loss='l1' is unknown; allowed values: \['mse', 'gaussian_nll'\]"),
        ("target", "sqrt", r"descriptor.target='sqrt' is unknown; allowed values: \['auto', 'log', 'linear'\]"),
        ("dim", 0, r"descriptor.dim must be an integer >= 1"),
        ("channels", [], r"descriptor.channels must list at least one"),
        ("val_fraction", 1.0, r"descriptor.val_fraction must be in \[0, 1\)"),
        ("lr", 0.0, r"descriptor.lr must be a finite number > 0"),
        ("cross_fit", 1, r"descriptor.cross_fit must be 0 \(off: one network\) or an integer >= 2.*got 1"),
        ("cross_fit", -2, r"descriptor.cross_fit must be an integer >= 0, got -2"),
    ],
)
def test_bad_options_name_the_key(option, value, match):
    with pytest.raises(ConfigError, match=match):
        Cnn(**{**FAST, option: value})


def test_the_options_reach_hydra():
    from hydra import compose, initialize_config_dir

    from tcp.cli import conf_dir

    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(
            config_name="train", overrides=["descriptor=cnn", "descriptor.dim=12", "descriptor.channels=[8,16]"]
        )
    d = plugins.instantiate(cfg.descriptor)
    assert isinstance(d, Cnn) and d.dim == 12 and d.channels == (8, 16) and d.trainable and not d.fitted


# ---- cross-fitting: out-of-fold scalar outputs for the training rows ---------------------------------


def memorisable_frames(n_frames, seed=0):
    """Frames whose two ROIs show one unique random pattern, with a random target: nothing generalises from
    one frame to another, but a network that saw a frame can memorise its target."""
    rng = np.random.default_rng(seed)
    patterns = rng.integers(0, 256, (n_frames, *SHAPE)).astype(np.uint8)
    y = np.exp(rng.normal(0, 0.5, n_frames))
    return np.repeat(patterns, 2, axis=0), np.repeat(y, 2), (np.arange(2 * n_frames) // 2).astype(str)


MEMORISE = {**FAST, "val_fraction": 0.0, "augment": False, "max_epochs": 40}  # no early stopping, no flips


def test_cross_fit_folds_keep_frames_together_and_balance():
    groups = np.repeat(np.arange(25), 2).astype(str)
    folds = cross_fit_folds(50, 3, groups, seed=4)
    assert folds.dtype == np.int64 and set(folds) == {0, 1, 2}
    assert np.all(folds[::2] == folds[1::2]), "both ROIs of a frame in one fold"
    assert sorted(np.bincount(folds[::2])) == [8, 8, 9], "frames dealt round-robin"
    np.testing.assert_array_equal(folds, cross_fit_folds(50, 3, groups, seed=4))
    assert not np.array_equal(folds, cross_fit_folds(50, 3, groups, seed=5))
    assert sorted(np.bincount(cross_fit_folds(7, 2))) == [3, 4], "no groups: every row its own"
    with pytest.raises(ValueError, match="descriptor.cross_fit=4 needs at least 4 frames"):
        cross_fit_folds(6, 4, np.repeat(["a", "b", "c"], 2))


def test_cross_fit_training_features_come_from_networks_that_did_not_see_them():
    patches, y, groups = memorisable_frames(40)
    # the plant works: one network fitted on every frame has memorised their targets
    single = Cnn(**MEMORISE).fit(patches, y, groups=groups)
    assert np.corrcoef(np.log(single.predict_target(patches)), np.log(y))[0, 1] > 0.95
    cf = Cnn(**{**MEMORISE, "cross_fit": 2})
    oof = cf.fit_transform_training(patches, y, groups=groups)
    assert oof.shape == (80, 1) and oof.dtype == np.float64 and cf.dim == 1 and cf.feature_names() == ["cnn_pred"]
    # out of fold, nothing is memorised: the features know nothing of the training rows' own targets ...
    assert abs(np.corrcoef(oof[:, 0], np.log(y))[0, 1]) < 0.5
    # ... while the mean of the two networks (one of which saw each row) does
    assert np.corrcoef(cf.transform(patches)[:, 0], np.log(y))[0, 1] > 0.8
    # oracle: network j is the single-network fit (seed + j) on the rows outside fold j, and fold j's rows
    # get its output, on the scale of all training rows' log targets
    folds = cross_fit_folds(80, 2, groups, seed=0)
    info = cf.fit_info
    assert info["cross_fit"] == 2 and [n["fold"] for n in info["networks"]] == [0, 1]
    for j in range(2):
        out = folds != j
        alone = Cnn(**{**MEMORISE, "seed": j, "target": "log"}).fit(patches[out], y[out], groups=groups[out])
        np.testing.assert_array_equal(cf._members[j].predict_target(patches), alone.predict_target(patches))
        assert info["networks"][j]["n_patches"] == out.sum() and info["networks"][j]["n_held_out"] == (~out).sum()
        t = np.log(alone.predict_target(patches[~out]))
        np.testing.assert_allclose(oof[~out, 0], (t - np.log(y).mean()) / np.log(y).std(), rtol=1e-10, atol=1e-10)
    assert info["n_fit"] == round(np.mean([n["n_fit"] for n in info["networks"]]), 1)


def test_cross_fit_transform_and_state_round_trip(data, tmp_path):
    patches, y = data
    groups = (np.arange(120) // 2).astype(str)
    cf = Cnn(**{**FAST, "max_epochs": 4, "cross_fit": 3}).fit(patches, y, groups=groups)
    X = cf.transform(patches)
    members = [np.log(m.predict_target(patches)) for m in cf._members]
    t = np.log(y)
    np.testing.assert_allclose(X[:, 0], (np.mean(members, axis=0) - t.mean()) / t.std(), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(cf.predict_target(patches), np.exp(np.mean(members, axis=0)), rtol=1e-10)
    assert cf.transform(patches[:0]).shape == (0, 1)
    arrays = cf.state_arrays()
    assert all(isinstance(v, np.ndarray) and not v.dtype.hasobject for v in arrays.values())
    assert {k.split("/")[0] for k in arrays if "/" in k} == {"member0", "member1", "member2"}
    restored = Cnn(**{**FAST, "max_epochs": 4, "cross_fit": 3}).load_state(arrays)
    np.testing.assert_array_equal(restored.transform(patches), X)
    # through model.npz, as tcp predict restores it
    model = GatedModel(lambda: ExactGPRegressor(kernel=RbfKernel(), max_iter=20), min_class_samples=10)
    model.fit(X, y, np.zeros(len(y), bool))
    config = OmegaConf.to_container(OmegaConf.structured(CnnConfig(**{**FAST, "max_epochs": 4, "cross_fit": 3})))
    model.attach_descriptor(cf, config)
    loaded = GatedModel.load(model.save(tmp_path / "model.npz", meta={"stages": {"descriptor": config}}))
    stage = loaded.restore_descriptor(plugins.instantiate(OmegaConf.create(loaded.meta["stages"]["descriptor"])))
    np.testing.assert_array_equal(stage.transform(patches), X)
    np.testing.assert_allclose(stage.transform(patches[:2]), X[:2], rtol=1e-5, atol=1e-6)  # tcp predict: 2 per frame
    # a state of another cross_fit is refused, naming both settings
    with pytest.raises(ValueError, match="holds 3 cross-fitted networks, this config has descriptor.cross_fit=2"):
        Cnn(**{**FAST, "cross_fit": 2}).load_state(arrays)
    with pytest.raises(ValueError, match=r"saved with descriptor.cross_fit >= 2; this config has .*cross_fit=0"):
        Cnn(**FAST).load_state(arrays)
    with pytest.raises(ValueError, match=r"saved with descriptor.cross_fit=0; this config has descriptor.cross_fit=3"):
        Cnn(**{**FAST, "cross_fit": 3}).load_state(cf._members[0].state_arrays())
    with pytest.raises(ValueError, match=r"lacks network 2 \(member2/...\)"):
        Cnn(**{**FAST, "cross_fit": 3}).load_state({k: v for k, v in arrays.items() if not k.startswith("member2/")})


def test_cross_fit_meets_the_descriptor_contract():
    """What tests/test_stage_contract.py checks of every descriptor (it builds the default config, cross_fit=0)."""
    from tcp.testing.inputs import make_patches

    patches = make_patches(6, False)
    d = Cnn(**{**FAST, "cross_fit": 2})
    assert d.trainable and d.dim == 1 and not d.fitted
    assert d.fit(patches, np.linspace(0.1, 1.0, 6)) is d and d.fitted
    X = d.transform(patches)
    assert X.shape == (6, d.dim) and X.dtype == np.float64 and np.all(np.isfinite(X))
    assert len(d.feature_names()) == d.dim and not np.all(X == X[0])
    assert d.transform(patches[:0]).shape == (0, 1)
    np.testing.assert_array_equal(d.transform(patches), X)


def test_cross_fit_dataset_gives_training_rows_their_out_of_fold_features(tmp_path, monkeypatch):
    monkeypatch.setenv("TCP_CACHE_DIR", str(tmp_path))
    patches, y, _ = memorisable_frames(50, seed=1)
    samples = make_samples(patches, y)
    train = np.arange(100) < 80  # the last 10 frames are the test split
    cf = Cnn(**{**MEMORISE, "cross_fit": 2})
    out, info = trained_features(samples, cf, train, key="cf")
    assert info["cache"] == "miss" and info["fit"]["n_patches"] == 80 and out.feature_names == ["cnn_pred"]
    # the training rows: the out-of-fold features fit_transform_training returns for them, the same networks
    oof = Cnn(**{**MEMORISE, "cross_fit": 2}).fit_transform_training(
        patches[train], y[train], groups=samples.group[train]
    )
    np.testing.assert_array_equal(out.X[train], oof)
    assert abs(np.corrcoef(out.X[train, 0], np.log(y[train]))[0, 1]) < 0.5, "no memorised target reaches the GP"
    # the test rows: the mean of the networks (transform); a cache hit and a restored state give the same
    np.testing.assert_array_equal(out.X[~train], cf.transform(patches[~train]))
    fresh = Cnn(**{**MEMORISE, "cross_fit": 2})
    again, info2 = trained_features(samples, fresh, train, key="cf")
    assert info2["cache"] == "hit"
    np.testing.assert_array_equal(again.X, out.X)
    np.testing.assert_array_equal(fresh.transform(patches[~train]), out.X[~train])
    # per-frame samples (pairing.combine=concat): a frame's two ROIs are one sample, its features side by side
    per_frame = samples.take(np.arange(0, 100, 2))
    per_frame = Samples(**{**per_frame.__dict__, "patches": patches.reshape(50, 2, *SHAPE), "side": np.full(50, -1)})
    tf = np.arange(50) < 40
    cc, _ = trained_features(per_frame, Cnn(**{**MEMORISE, "max_epochs": 3, "cross_fit": 2}), tf, combine="concat")
    assert cc.X.shape == (50, 2) and cc.feature_names == ["left.cnn_pred", "right.cnn_pred"]
    oof_roi = Cnn(**{**MEMORISE, "max_epochs": 3, "cross_fit": 2}).fit_transform_training(
        patches[:80], y[:80], groups=np.repeat(per_frame.group[tf], 2)
    )
    np.testing.assert_array_equal(cc.X[tf], oof_roi.reshape(40, 2))


# ---- end to end: tcp train descriptor=cnn on the small simulated data -------------------------------


@pytest.mark.slow
def test_train_with_the_cnn_descriptor_end_to_end(tcp_session, tmp_path):
    from mlflow.tracking import MlflowClient

    from tcp.data.perframe import process_image
    from tcp.data.runlog import read_image, read_runlog

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    common = [
        "data=sim_small",
        "descriptor=cnn",
        "descriptor.max_epochs=3",
        # a network of this test's own: test_end_to_end trains [8,16,16] on the same data and split, and the
        # session cache would answer this test's first run with it (the suite's order decides which runs first)
        "descriptor.channels=[8,16,12]",
        f"tracking.uri={uri}",
        "progress=false",
    ]

    def train(*extra, out):  # in the tcp_session process (tests/tcp_session.py): its imports paid once
        return tcp_session.run(tmp_path, "train", *common, f"hydra.run.dir={tmp_path / out}", *extra).stdout

    out = train(out="a")
    assert "Test RMSE, g (thesis Table 4.3)" in out
    assert "descriptor Cnn fitted on the training split (" in out and "3 epochs" in out
    # a CD-gate change reuses the trained features: the CNN is trained once per split
    out2 = train("tnud.cd_gate=0.45", out="b")
    assert "from the trained-feature cache" in out2

    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("tcp")
    runs = {r.data.params["tnud.cd_gate"]: r for r in client.search_runs([exp.experiment_id])}
    run = runs["0.5"]
    assert run.info.status == "FINISHED" and run.data.tags["stage.descriptor"] == "Cnn"
    m = run.data.metrics
    assert (
        m["descriptor.epochs"] == 3
        and m["descriptor.cache_hit"] == 0
        and runs["0.45"].data.metrics["descriptor.cache_hit"] == 1
    )
    assert np.isfinite(m["tnud.all.rmse"]) and m["descriptor.fit_time_s"] > 0
    report = json.loads((tmp_path / "a" / "report.json").read_text())
    assert report["descriptor_fit"]["fit"]["n_fit"] + report["descriptor_fit"]["fit"]["n_val"] == m["n.train.all"]

    # the saved model rebuilds the fitted CNN, and a training image predicts what the run predicted
    model = GatedModel.load(tmp_path / "a" / "model.npz")
    meta = model.meta
    stages = {k: plugins.instantiate(OmegaConf.create(meta["stages"][k])) for k in ("roi", "tnud", "descriptor")}
    model.restore_descriptor(stages["descriptor"])
    local = client.download_artifacts(run.info.run_id, "predictions.csv", str(tmp_path))
    import pandas as pd

    pred = pd.read_csv(local)
    row = pred.iloc[0]
    from tcp.data.sources import resolve_runs

    run_dir = next(
        p for p in resolve_runs({"source": "sim", "preset": "small", "sim": {}}, progress=False) if p.name == row["run"]
    )
    log = read_runlog(run_dir)
    i = int(np.flatnonzero(log.frame_id == row["frame_id"])[0])
    image = read_image(log.image_path(i))
    fo = process_image(image, log.calibration, log.robot, stages["roi"], stages["tnud"], stages["descriptor"])
    assert fo.features is not None and fo.features.shape == (2, stages["descriptor"].dim)
    label = np.asarray(stages["tnud"].label(fo.tnud), dtype=bool)
    side = int(row["side"])
    got = model.predict(fo.features[side : side + 1], label[side : side + 1]).mean[0]
    assert got == pytest.approx(row["mean"], rel=1e-5, abs=1e-6)
    # and tcp predict's Predictor (the product path) restores the CNN from the model file by itself
    from tcp.online.predict import Predictor

    frame = Predictor.load(tmp_path / "a" / "model.npz")(image)
    assert frame.mean[side] == pytest.approx(row["mean"], rel=1e-5, abs=1e-6)
