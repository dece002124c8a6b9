"""Classes that moved keep loading under their old names, and only those.

The GP regressors and kernels were registered as ``tcp.stages.regressor.<Name>`` until they moved to
``tcp.gp``; model files, fit-cache entries and saved configs written before name the old targets.
:data:`tcp.core.plugins.LEGACY_TARGETS` maps each old name to the current target before any check, and nothing
else is accepted.
"""

import importlib
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from tcp.core import plugins
from tcp.core.errors import ConfigError
from tcp.gp.exact import ExactGPRegressor
from tcp.gp.kernels import RbfKernel
from tcp.model.gated import FitCache, GatedModel, check_regressor_entry
from tcp.core.plugins import LEGACY_TARGETS, check_stage_node, resolve_class
from tcp.stages.regressor import stage_specs

FIXTURES = Path(__file__).parent / "fixtures" / "models"
GATED = FIXTURES / "tcp.gated_model-1-gated.npz"
PREDICTOR = FIXTURES / "tcp.gated_model-1-predictor.npz"
OLD_REGRESSOR = "tcp.stages.regressor.ExactGPRegressor"
OLD_KERNEL = "tcp.stages.regressor.RbfKernel"
REQUIRED = {"regressor": "from_state", "kernel": "build"}
sys.path.insert(0, str(FIXTURES.parent))
import make_models  # noqa: E402  (the fixtures' own generator: synthetic_image)


def _kind_of(target: str) -> str:
    kinds = [k for k in ("regressor", "kernel") if target in plugins.registered_targets(k)]
    assert len(kinds) == 1, f"{target} is registered for {kinds}"
    return kinds[0]


def _import(dotted: str):
    module, _, attr = dotted.rpartition(".")
    return getattr(importlib.import_module(module), attr)


def _document(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return json.loads(str(z["__meta__"][()]))


# ---- (a) the table ------------------------------------------------------------------------------------


@pytest.mark.parametrize("old, new", sorted(LEGACY_TARGETS.items()))
def test_each_legacy_name_is_the_same_class_as_its_registered_target(old, new):
    kind = _kind_of(new)  # the current name is a registered target ...
    assert old not in plugins.registered_targets(kind)  # ... the old one is not: it is only mapped
    cls = _import(new)
    assert _import(old) is cls  # the old path still imports the same class object (re-exported)
    assert resolve_class(old, kind, REQUIRED[kind]) is cls
    assert resolve_class(new, kind, REQUIRED[kind]) is cls
    assert new.startswith("tcp.gp.") and old == "tcp.stages.regressor." + new.rpartition(".")[2]


def test_the_table_covers_every_stage_that_moved():
    """Every stage tcp.stages.regressor registers was a registered ``tcp.stages.regressor.<Name>`` target."""
    moved = {spec.config._target_ for spec in stage_specs()}
    assert set(LEGACY_TARGETS.values()) == moved
    assert set(LEGACY_TARGETS) == {"tcp.stages.regressor." + t.rpartition(".")[2] for t in moved}


# ---- (b) what old tcp wrote loads and predicts as it did -------------------------------------------------


@pytest.mark.parametrize("path", [GATED, PREDICTOR], ids=lambda p: p.name)
def test_the_fixtures_name_the_legacy_targets(path):
    """The model-format fixtures were written before the move: they exercise the legacy path (if they are
    ever rewritten by a tcp that writes the new names, this test says so)."""
    doc = _document(path)
    assert doc["regressors"], path
    for name, entry in doc["regressors"].items():
        assert entry["class"] == entry["state"]["class"] == OLD_REGRESSOR, name
        assert entry["state"]["kernel"]["class"] == OLD_KERNEL, name
    if path == PREDICTOR:
        assert doc["meta"]["regressor"]["_target_"] == OLD_REGRESSOR
        assert doc["meta"]["regressor"]["kernel"]["_target_"] == OLD_KERNEL


def test_a_gated_model_naming_the_legacy_targets_loads_and_predicts_as_it_did(tmp_path):
    expected = json.loads(GATED.with_suffix(".json").read_text())
    model = GatedModel.load(GATED)
    X, lab = np.array(expected["X"]), np.array(expected["non_uniform"])
    for name, pred in (("gated", model.predict(X, lab)), ("pooled", model.predict_pooled(X))):
        for f in ("mean", "std_f", "std_y"):
            np.testing.assert_allclose(
                getattr(pred, f), expected[name][f], rtol=1e-10, atol=1e-12, err_msg=f"{name}.{f}"
            )
    for reg in model.regressors.values():  # the rest of the code sees the current classes only
        assert type(reg) is ExactGPRegressor and type(reg.kernel) is RbfKernel
    again = _document(model.save(tmp_path / "again.npz"))  # and writes their current names
    for entry in again["regressors"].values():
        assert entry["class"] == "tcp.gp.exact.ExactGPRegressor"
        assert entry["state"]["kernel"]["class"] == "tcp.gp.kernels.RbfKernel"


def test_a_trained_model_naming_the_legacy_targets_predicts_an_image_as_it_did():
    from tcp.online.predict import Predictor

    expected = json.loads(PREDICTOR.with_suffix(".json").read_text())
    frame = Predictor.load(PREDICTOR)(make_models.synthetic_image())
    np.testing.assert_array_equal(frame.non_uniform, expected["non_uniform"])
    for f in ("mean", "std", "std_f", "q05", "q95"):
        np.testing.assert_allclose(getattr(frame, f), expected[f], rtol=1e-10, atol=1e-12, err_msg=f)


def test_a_legacy_config_node_is_checked_and_built_under_its_current_name():
    node = {"_target_": OLD_REGRESSOR, "max_iter": 5, "kernel": {"_target_": OLD_KERNEL, "ard": False}}
    checked = check_stage_node("regressor", node, "model.npz")
    assert checked == {
        "_target_": "tcp.gp.exact.ExactGPRegressor",
        "max_iter": 5,
        "kernel": {"_target_": "tcp.gp.kernels.RbfKernel", "ard": False},
    }
    assert node["_target_"] == OLD_REGRESSOR and node["kernel"]["_target_"] == OLD_KERNEL  # the caller's node stays
    for given in (node, OmegaConf.create(node)):
        reg = plugins.instantiate(given)  # kind found from the (mapped) target
        assert type(reg) is ExactGPRegressor and type(reg.kernel) is RbfKernel and reg.max_iter == 5
    with pytest.raises(
        ConfigError,
        match=r"regressor.kernel: unknown option\(s\) \['nu'\] of regressor/kernel stage "
        r"tcp.gp.kernels.RbfKernel",
    ):
        check_stage_node("regressor", {**node, "kernel": {"_target_": OLD_KERNEL, "nu": 0.5}}, "model.npz")


def test_a_fit_cache_entry_naming_the_legacy_targets_is_read(tmp_path):
    rng = np.random.default_rng(0)
    X, y = rng.normal(size=(30, 2)), rng.normal(size=30)
    cache = FitCache(tmp_path, {"_target_": "tcp.gp.exact.ExactGPRegressor", "max_iter": 5})
    reg = ExactGPRegressor(max_iter=5).fit(X, y)
    path = cache.put(X, y, reg)
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    doc = json.loads(str(arrays["__meta__"][()]))
    assert doc["class"] == "tcp.gp.exact.ExactGPRegressor"
    doc["class"] = doc["state"]["class"] = OLD_REGRESSOR  # as the tcp before the move wrote it
    doc["state"]["kernel"]["class"] = OLD_KERNEL
    arrays["__meta__"] = np.array(json.dumps(doc))
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an unreadable entry warns and refits: it must not happen here
        back = cache.get(X, y)
    assert type(back) is ExactGPRegressor
    np.testing.assert_array_equal(back.predict(X).mean, reg.predict(X).mean)


# ---- (c) nothing else is accepted ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "dotted, kind",
    [
        ("tcp.stages.regressor.os", "regressor"),
        ("tcp.gp.linalg.cholesky_with_jitter", "regressor"),
        ("tcp.gp.linalg.cholesky_with_jitter", "kernel"),
        ("tcp.stages.regressor.ScaledKernel", "kernel"),
        ("tcp.gp.kernels.ScaledKernel", "kernel"),
        ("tcp.stages.regressor.MaternKernel", "kernel"),
        (OLD_KERNEL, "regressor"),  # a legacy name maps to its own kind's target only
        (OLD_REGRESSOR, "kernel"),
    ],
)
def test_an_unregistered_name_is_refused_as_before(dotted, kind):
    with pytest.raises(ValueError, match=rf"{kind} class '{dotted}' is not a registered {kind} stage; registered: "):
        resolve_class(dotted, kind, REQUIRED[kind])
    group = plugins.KINDS[kind]
    with pytest.raises(ConfigError, match=rf"model.npz: {kind}._target_ '{dotted}' is not a registered {group} stage"):
        check_stage_node(kind, {"_target_": dotted}, "model.npz")
    with pytest.raises(ConfigError, match=rf"model.npz: {kind}._target_ '{dotted}' is not a registered {group} stage"):
        plugins.instantiate({"_target_": dotted}, kind=kind, source="model.npz")


@pytest.mark.parametrize("dotted", ["tcp.stages.regressor.os", "tcp.gp.linalg.cholesky_with_jitter"])
def test_instantiate_refuses_an_unregistered_name_without_a_kind(dotted):
    with pytest.raises(
        ConfigError, match=rf"could not build stage {dotted}: it is not the _target_ of any registered stage"
    ):
        plugins.instantiate(OmegaConf.create({"_target_": dotted}))


def test_a_saved_entry_with_an_unregistered_class_is_refused_before_import():
    state = _document(GATED)["regressors"]["pooled"]["state"]
    entry = {"class": OLD_REGRESSOR, "state": state}
    check_regressor_entry(entry, "model.npz", "regressors.pooled")  # the legacy names pass
    bad = {
        "class": OLD_REGRESSOR,
        "state": {**state, "kernel": {"class": "tcp.stages.regressor.ScaledKernel", "config": {"ard": False}}},
    }
    with pytest.raises(
        ConfigError,
        match=r"regressors.pooled.state.kernel: class 'tcp.stages.regressor.ScaledKernel' is "
        r"not a registered kernel stage",
    ):
        check_regressor_entry(bad, "model.npz", "regressors.pooled")
    with pytest.raises(ConfigError, match=r"regressors.pooled: class 'tcp.stages.regressor.os' is not a registered"):
        check_regressor_entry({**entry, "class": "tcp.stages.regressor.os"}, "model.npz", "regressors.pooled")


def test_a_legacy_target_outside_a_stage_node_is_still_refused():
    """The mapping applies where a stage node names its target; a ``_target_`` anywhere else is refused,
    legacy name or not."""
    with pytest.raises(ConfigError, match=rf"regressor.max_iter: the _target_ '{OLD_REGRESSOR}' is refused here"):
        check_stage_node("regressor", {"_target_": OLD_REGRESSOR, "max_iter": {"_target_": OLD_REGRESSOR}}, "model.npz")
    state = _document(GATED)["regressors"]["pooled"]["state"]
    entry = {"class": OLD_REGRESSOR, "state": {**state, "info": {"x": {"_target_": OLD_KERNEL}}}}
    with pytest.raises(ConfigError, match=rf"regressors.pooled.state.info.x: the _target_ '{OLD_KERNEL}' is refused"):
        check_regressor_entry(entry, "model.npz", "regressors.pooled")
