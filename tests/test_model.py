"""TNUD-gated model: routing, fallback, save/load without pickle."""

import json
import pickle

import numpy as np
import pytest

from tcp.gp.exact import ExactGPRegressor
from tcp.gp.kernels import RbfKernel
from tcp.model.gated import GatedModel


def factory():
    return ExactGPRegressor(kernel=RbfKernel(), max_iter=50)


def make_data(n_uniform, n_non_uniform, d=3, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n_uniform + n_non_uniform, d))
    label = np.r_[np.zeros(n_uniform, bool), np.ones(n_non_uniform, bool)]
    # the two classes follow different functions: a gated model must keep them apart
    y = np.where(label, 2.0 + np.sin(2 * X[:, 0]), 0.3 * X[:, 1]) + 0.05 * rng.normal(size=len(X))
    perm = rng.permutation(len(X))
    return X[perm], y[perm], label[perm]


@pytest.fixture(scope="module")
def fitted():
    X, y, label = make_data(40, 35)
    return GatedModel(factory, min_class_samples=10).fit(X, y, label), X, y, label


def test_routing_uses_each_class_gp(fitted):
    model, _, _, _ = fitted
    Xt, _, lt = make_data(8, 9, seed=1)
    assert set(model.regressors) == {"pooled", "uniform", "non_uniform"} and model.fallbacks == {}
    pred = model.predict(Xt, lt)
    for name, mask in (("non_uniform", lt), ("uniform", ~lt)):
        direct = model.regressors[name].predict(Xt[mask])
        np.testing.assert_array_equal(pred.mean[mask], direct.mean)
        np.testing.assert_array_equal(pred.std_y[mask], direct.std_y)
        np.testing.assert_array_equal(pred.std_f[mask], direct.std_f)
    pooled = model.predict_pooled(Xt)
    np.testing.assert_array_equal(pooled.mean, model.regressors["pooled"].predict(Xt).mean)
    assert np.max(np.abs(pooled.mean - pred.mean)) > 1e-3  # the class GPs are not the pooled one
    assert model.n_train == {"pooled": 75, "uniform": 40, "non_uniform": 35}
    # 0/1 labels route like bools
    np.testing.assert_array_equal(model.predict(Xt, lt.astype(int)).mean, pred.mean)


def test_class_with_too_few_samples_falls_back_to_pooled():
    X, y, label = make_data(40, 6, seed=2)
    model = GatedModel(factory, min_class_samples=10).fit(X, y, label)
    assert set(model.fallbacks) == {"non_uniform"}
    assert "6 training sample(s) < min_class_samples=10" in model.fallbacks["non_uniform"]
    assert "non_uniform" not in model.regressors and model.info()["fallback_non_uniform"] is True
    Xt, _, lt = make_data(5, 5, seed=3)
    pred = model.predict(Xt, lt)
    np.testing.assert_array_equal(pred.mean[lt], model.regressors["pooled"].predict(Xt[lt]).mean)
    np.testing.assert_array_equal(pred.mean[~lt], model.regressors["uniform"].predict(Xt[~lt]).mean)


def test_save_load_round_trip_without_pickle(fitted, tmp_path, monkeypatch):
    model, _, _, _ = fitted
    path = model.save(tmp_path / "model.npz", meta={"regressor": {"_target_": "x", "max_iter": 50}, "gate": 0.3})

    def no_pickle(*args, **kwargs):
        raise AssertionError("pickle was used")

    monkeypatch.setattr(pickle, "load", no_pickle)
    monkeypatch.setattr(pickle, "loads", no_pickle)
    loaded = GatedModel.load(path)
    with np.load(path, allow_pickle=False) as z:
        assert all(not z[k].dtype.hasobject for k in z.files)
    Xt, _, lt = make_data(6, 7, seed=4)
    a, b = model.predict(Xt, lt), loaded.predict(Xt, lt)
    for f in ("mean", "std_f", "std_y"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    np.testing.assert_array_equal(model.predict_pooled(Xt).std_y, loaded.predict_pooled(Xt).std_y)
    assert loaded.meta == {"regressor": {"_target_": "x", "max_iter": 50}, "gate": 0.3}
    assert loaded.fallbacks == model.fallbacks and loaded.n_train == model.n_train
    assert loaded.info() == model.info()
    assert isinstance(loaded.tcp_version, str)
    assert [p.name for p in tmp_path.iterdir()] == ["model.npz"]  # no temporary file left behind


def test_failed_save_keeps_the_old_file(fitted, tmp_path):
    model, _, _, _ = fitted
    path = model.save(tmp_path / "model.npz")
    before = path.read_bytes()
    with pytest.raises(ValueError, match="JSON"):
        model.save(path, meta={"bad": object()})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["model.npz"]


def test_load_refuses_a_class_outside_tcp(fitted, tmp_path):
    model, _, _, _ = fitted
    path = model.save(tmp_path / "model.npz")
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    doc = json.loads(str(arrays["__meta__"][()]))
    doc["regressors"]["pooled"]["class"] = "subprocess.Popen"
    arrays["__meta__"] = np.array(json.dumps(doc))
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(
        ValueError, match=r"regressors.pooled: class 'subprocess.Popen' is not a registered regressor stage"
    ):
        GatedModel.load(bad)


def test_bad_input(fitted):
    model, X, y, label = fitted
    with pytest.raises(ValueError, match=r"non_uniform must have shape \(75,\)"):
        GatedModel(factory).fit(X, y, label[:-1])
    with pytest.raises(ValueError, match="bool or 0/1"):
        model.predict(X[:3], np.array([0, 2, 1]))
    with pytest.raises(RuntimeError, match="not fitted"):
        GatedModel(factory).predict(X, label)
    Xn = X.copy()
    Xn[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        GatedModel(factory).fit(Xn, y, label)
    empty = model.predict(np.empty((0, 3)), np.empty(0, bool))
    assert empty.mean.shape == empty.std_y.shape == (0,)


def test_gated_prediction_carries_quantiles(fitted):
    model, _, _, _ = fitted
    Xt, _, lt = make_data(4, 5, seed=5)
    pred = model.predict(Xt, lt)
    direct = model.regressors["uniform"].predict(Xt[~lt])
    np.testing.assert_array_equal(pred.q05[~lt], direct.q05)
    np.testing.assert_array_equal(pred.q95[~lt], direct.q95)
    assert np.all(pred.q05 < pred.mean) and np.all(pred.mean < pred.q95)


class TinyTrainable:
    """A stand-in trainable descriptor: its fitted state is a scale vector and a name."""

    trainable = True

    def __init__(self, scale=None):
        self.scale = scale
        self.fit_info = {"epochs": 3, "loss": [0.5, 0.25, 0.125]}

    def state_arrays(self):
        return {
            "net/scale": np.asarray(self.scale, np.float32),
            "input_shape": np.array([4, 5], np.int64),
            "format": np.array("tiny/1"),
        }

    def load_state(self, arrays):
        assert str(arrays["format"]) == "tiny/1"
        self.scale = np.asarray(arrays["net/scale"])
        return self


def test_descriptor_state_round_trip(fitted, tmp_path):
    model, _, _, _ = fitted
    assert GatedModel.load(model.save(tmp_path / "plain.npz")).descriptor_state is None
    model = GatedModel.load(model.save(tmp_path / "copy.npz"))  # a copy: the module fixture stays unchanged
    desc = TinyTrainable(scale=[1.5, -2.0, 0.25])
    model.attach_descriptor(desc, {"_target_": "tests.test_model.TinyTrainable"})
    path = model.save(tmp_path / "model.npz")
    with np.load(path, allow_pickle=False) as z:
        assert z["descriptor/arrays/net/scale"].dtype == np.float32
    loaded = GatedModel.load(path)
    state = loaded.descriptor_state
    assert state["class"] == f"{TinyTrainable.__module__}.TinyTrainable"
    assert state["config"] == {"_target_": "tests.test_model.TinyTrainable"}
    assert state["fit_info"] == {"epochs": 3, "loss": [0.5, 0.25, 0.125]}
    assert set(state["arrays"]) == {"net/scale", "input_shape", "format"}
    fresh = loaded.restore_descriptor(TinyTrainable())
    np.testing.assert_array_equal(fresh.scale, np.float32([1.5, -2.0, 0.25]))
    np.testing.assert_array_equal(state["arrays"]["input_shape"], [4, 5])


def test_descriptor_state_errors(fitted):
    model, _, _, _ = fitted
    plain = GatedModel(factory)
    with pytest.raises(ValueError, match="carries no fitted state for the trainable descriptor TinyTrainable"):
        plain.restore_descriptor(TinyTrainable())
    with pytest.raises(ValueError, match="has no state_arrays"):
        plain.attach_descriptor(object(), {})

    class Other(TinyTrainable):
        pass

    plain.attach_descriptor(TinyTrainable(scale=[1.0]), {})
    with pytest.raises(ValueError, match=r"saved by \S*test_model.TinyTrainable, not \S*Other"):
        plain.restore_descriptor(Other())

    class ObjectState(TinyTrainable):
        def state_arrays(self):
            return {"names": np.array(["a", None], dtype=object)}

    with pytest.raises(ValueError, match=r"\['names'\] are object arrays"):
        plain.attach_descriptor(ObjectState(), {})


# -- the fit cache ---------------------------------------------------------------------------------------
def test_fit_cache_returns_the_same_fits_and_keys_on_data_and_config(tmp_path):
    from tcp.model.gated import FitCache

    X, y, lab = make_data(60, 30)
    cfg = {"_target_": "tcp.gp.exact.ExactGPRegressor", "kernel": "rbf"}
    first = GatedModel(factory, fit_cache=FitCache(tmp_path, cfg)).fit(X, y, lab)
    assert first.fit_cache_hits == [] and len(list(tmp_path.glob("*.npz"))) == 3
    again = GatedModel(factory, fit_cache=FitCache(tmp_path, cfg)).fit(X, y, lab)
    assert again.fit_cache_hits == ["pooled", "uniform", "non_uniform"]
    a, b = first.predict(X, lab), again.predict(X, lab)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.std_y, b.std_y)
    # one class's samples change (a CD-gate sweep moves samples between classes): the rest still hits
    lab2 = lab.copy()
    lab2[0] = ~lab2[0]
    moved = GatedModel(factory, fit_cache=FitCache(tmp_path, cfg)).fit(X, y, lab2)
    assert moved.fit_cache_hits == ["pooled"]
    # another config or other targets: no hit
    other = GatedModel(factory, fit_cache=FitCache(tmp_path, {**cfg, "kernel": "matern52"})).fit(X, y, lab)
    assert other.fit_cache_hits == []
    assert FitCache(tmp_path, cfg).key(X, y) != FitCache(tmp_path, cfg).key(X, y + 1e-12)


def test_a_damaged_fit_cache_entry_is_refitted_with_a_warning(tmp_path):
    from tcp.model.gated import FitCache

    X, y, lab = make_data(40, 20)
    cache = FitCache(tmp_path, {"k": 1})
    GatedModel(factory, fit_cache=cache).fit(X, y, lab)
    entry = tmp_path / f"{cache.key(X, y)}.npz"
    entry.write_bytes(entry.read_bytes()[:100])  # truncated, as by a full disk
    with pytest.warns(UserWarning, match="unreadable"):
        m = GatedModel(factory, fit_cache=cache).fit(X, y, lab)
    assert "pooled" not in m.fit_cache_hits
    np.testing.assert_allclose(m.predict_pooled(X).mean, GatedModel(factory).fit(X, y, lab).predict_pooled(X).mean)


def test_gated_prediction_keeps_the_log_normal_predictive_of_each_class():
    from tcp.experiment import class_metrics

    X, y, lab = make_data(50, 30)
    y = np.exp(y)  # positive costs
    logf = lambda: ExactGPRegressor(kernel=RbfKernel(), max_iter=50, target_transform="log")  # noqa: E731
    model = GatedModel(logf).fit(X, y, lab)
    pred = model.predict(X, lab)
    assert pred.transform == "log" and pred.z_mean is not None
    for k, name in enumerate(("uniform", "non_uniform")):
        own = model.regressor_for(name).predict(X[lab == k])
        np.testing.assert_array_equal(pred.z_mean[lab == k], own.z_mean)
        np.testing.assert_array_equal(pred.z_std[lab == k], own.z_std)
    m = class_metrics(y, pred, lab, "tnud")
    from scipy.stats import lognorm

    want = -np.mean(lognorm(s=pred.z_std, scale=np.exp(pred.z_mean)).logpdf(y))
    assert m["tnud.all.nlpd"] == pytest.approx(want, rel=1e-10)
    # a Gaussian regressor in the mix: no transform for the whole prediction, the Gaussian metrics apply
    mixed = GatedModel(factory).fit(X, y, lab)
    assert mixed.predict(X, lab).transform == "none" and mixed.predict(X, lab).z_mean is None
