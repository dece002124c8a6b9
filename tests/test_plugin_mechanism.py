"""A stage can be added without editing tcp: a throwaway plugin distribution, written by the test.

The test writes a minimal *installed distribution* into ``tmp_path`` — a package module holding a
stage, and a ``tcp_throwaway-0.1.dist-info`` folder with ``METADATA`` and ``entry_points.txt``
declaring the group ``tcp.stages`` — and puts ``tmp_path`` on ``sys.path``. That is all ``pip
install`` leaves behind that ``importlib.metadata`` reads, so no fresh environment is needed. Then:
``discover_stages()`` finds it under its distribution's name, Hydra composes ``descriptor=throwaway``
once it is registered, and once it is gone again a config that names it fails with an error that lists
the options that do exist (in this process and in a fresh ``tcp`` process).

Hydra's ConfigStore is a process-wide singleton and :func:`tcp.core.plugins.register_stages` registers once
per process (it caches ``tcp.core.plugins._registered``). The fixture ``fresh_registration`` gives each test
a fresh one: it swaps in a copy of ``ConfigStore.instance().repo`` and sets ``_registered = None``, both
undone by ``monkeypatch`` afterwards, so the plugin never leaks into other tests (Hydra's own plugin
configs are loaded first, so that the restored original lacks nothing Hydra stored meanwhile).
"""

from __future__ import annotations

import copy
import importlib
import os
import subprocess
import sys
import textwrap
from typing import Protocol

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore
from hydra.core.plugins import Plugins
from omegaconf import OmegaConf

from tcp import testing
from tcp.core import plugins
from tcp.cli import conf_dir
from tcp.core.errors import ConfigError
from tcp.gp.predictive import Prediction

MODULE = "tcp_throwaway_stage"
DIST = "tcp-throwaway"

STAGE_SOURCE = '''
"""A throwaway descriptor: the mean gray value of the patch, times a scale."""

from collections import Counter
from dataclasses import dataclass

import numpy as np

from tcp.stages import StageSpec


@dataclass
class MeanGrayConfig:
    _target_: str = "tcp_throwaway_stage.MeanGray"
    scale: float = 1.0


class MeanGray:
    trainable, colour, dim = False, False, 1

    def __init__(self, scale=1.0):
        self.scale = float(scale)
        self.notes = Counter()  # nothing to report (a member of the Descriptor protocol)

    def fit(self, patches, y=None):
        return self

    def transform(self, patches):
        if not isinstance(patches, np.ndarray) or patches.dtype != np.uint8 or patches.ndim != 3:
            raise ValueError("MeanGray.transform expects patches of shape (N, h, w) and dtype uint8")
        return self.scale * patches.reshape(len(patches), -1).mean(axis=1, keepdims=True).astype(np.float64)

    def feature_names(self):
        return ["mean_gray"]


def stage_specs():
    return [StageSpec("descriptor", "throwaway", MeanGrayConfig, "mean gray value (a test plugin)")]
'''


def write_distribution(root, dist, module, source, entry_points):
    """Write what an installed distribution leaves on sys.path: its module and its .dist-info folder."""
    root.mkdir(parents=True, exist_ok=True)
    if source is not None:
        (root / f"{module}.py").write_text(textwrap.dedent(source))
    info = root / f"{dist.replace('-', '_')}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[tcp.stages]\n" + "".join(f"{k} = {v}\n" for k, v in entry_points.items()))
    return root


@pytest.fixture
def throwaway(tmp_path, monkeypatch):
    """The throwaway plugin 'installed' on sys.path (removed again by monkeypatch)."""
    root = write_distribution(tmp_path / "site", DIST, MODULE, STAGE_SOURCE, {"throwaway": f"{MODULE}:stage_specs"})
    monkeypatch.syspath_prepend(str(root))  # also invalidates importlib's caches
    yield root
    sys.modules.pop(MODULE, None)


@pytest.fixture
def fresh_registration(monkeypatch):
    """A ConfigStore and a tcp registration as in a fresh process, restored after the test."""
    Plugins.instance()  # Hydra stores its own plugins' configs on first use: before the copy, so they outlive it
    cs = ConfigStore.instance()
    monkeypatch.setattr(cs, "repo", copy.deepcopy(cs.repo))
    monkeypatch.setattr(plugins, "_registered", None)

    def reset():
        """Forget every stage registered so far, as a new process would (Hydra's own configs stay)."""
        for r in plugins._registered or []:
            node = cs.repo
            for part in r.group.split("/"):
                node = node.get(part, {})
            node.pop(f"{r.spec.name}.yaml", None)
        plugins._registered = None

    return reset


def uninstall(root):
    sys.path.remove(str(root))
    sys.modules.pop(MODULE, None)
    importlib.invalidate_caches()


def compose_train(overrides):
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose(config_name="train", overrides=list(overrides))


def other_descriptors():
    """The descriptors installed besides the throwaway plugin."""
    return [r.spec.name for r in plugins.discover_stages() if r.spec.kind == "descriptor" and r.distribution != DIST]


def test_discover_finds_the_plugin_under_its_distribution(throwaway):
    found = {(r.group, r.spec.name): r for r in plugins.discover_stages()}
    r = found[("descriptor", "throwaway")]
    assert r.distribution == DIST
    assert r.entry_point == f"{MODULE}:stage_specs"
    assert r.spec.config.__module__ == MODULE
    assert ("descriptor", "sfta") in found and found[("descriptor", "sfta")].distribution == "tcp"
    row = next(line for line in plugins.format_stage_table(list(found.values())).splitlines() if "throwaway" in line)
    assert row.split()[:3] == ["descriptor", "throwaway", DIST]


def test_hydra_composes_the_plugin_once_registered(throwaway, fresh_registration):
    stages = plugins.register_stages(conf_dir())
    assert "throwaway" in [r.spec.name for r in stages]
    cfg = compose_train(["descriptor=throwaway", "descriptor.scale=2"])
    assert cfg.descriptor._target_ == f"{MODULE}.MeanGray" and cfg.descriptor.scale == 2.0
    stage = plugins.instantiate(cfg.descriptor)
    patches = np.stack([np.full((4, 5), 10, np.uint8), np.arange(20, dtype=np.uint8).reshape(4, 5)])
    np.testing.assert_array_equal(stage.transform(patches), [[20.0], [19.0]])  # 2 * mean gray
    with pytest.raises(Exception, match="scael"):  # its options are typed like any built-in's
        compose_train(["descriptor=throwaway", "descriptor.scael=2"])


def test_removed_plugin_fails_with_the_available_options(throwaway, fresh_registration):
    plugins.register_stages(conf_dir())
    saved = compose_train(["descriptor=throwaway"]).descriptor  # e.g. a run's saved config
    uninstall(throwaway)
    fresh_registration()  # a new process: nothing registered yet
    assert "throwaway" not in [r.spec.name for r in plugins.register_stages(conf_dir())]
    with pytest.raises(Exception, match=r"(?s)descriptor/throwaway.*Available options in 'descriptor'.*sfta") as e:
        compose_train(["descriptor=throwaway"])
    assert "throwaway" not in str(e.value).split("Available options", 1)[1]
    with pytest.raises(ConfigError, match=rf"could not build stage {MODULE}\.MeanGray.*{MODULE}"):
        plugins.instantiate(saved)


def _tcp(*args, pythonpath=None, cwd):
    exe = os.path.join(os.path.dirname(sys.executable), "tcp")
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if pythonpath:
        env["PYTHONPATH"] = str(pythonpath)
    return subprocess.run([exe, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_tcp_plugins_lists_it(throwaway, capsys):
    from tcp.cli import main

    assert main(["plugins"]) == 0
    rows = [line.split()[:3] for line in capsys.readouterr().out.splitlines()]
    assert ["descriptor", "throwaway", DIST] in rows and ["descriptor", "sfta", "tcp"] in rows


@pytest.mark.slow  # fresh Python processes
def test_a_fresh_tcp_process_uses_the_plugin_and_then_refuses_it_once_gone(throwaway, tmp_path):
    job = _tcp(
        "train", "descriptor=throwaway", "descriptor.scale=3", "--cfg", "job", pythonpath=throwaway, cwd=tmp_path
    )
    assert job.returncode == 0, job.stderr
    assert OmegaConf.create(job.stdout).descriptor == {"_target_": f"{MODULE}.MeanGray", "scale": 3.0}
    gone = _tcp("train", "descriptor=throwaway", "--cfg", "job", cwd=tmp_path)  # "uninstalled": not on its path
    assert gone.returncode != 0
    message = gone.stderr + gone.stdout
    assert "descriptor/throwaway" in message and "Available options in 'descriptor'" in message, message
    available = message.split("Available options in 'descriptor'", 1)[1]
    assert "throwaway" not in available.split("Config search path")[0]
    assert all(name in available for name in other_descriptors())


def test_two_distributions_with_one_stage_name_are_refused(throwaway, tmp_path, monkeypatch):
    source = STAGE_SOURCE.replace('"throwaway", MeanGrayConfig', '"sfta", MeanGrayConfig').replace(
        MODULE, "tcp_dup_stage"
    )
    root = write_distribution(
        tmp_path / "dup", "tcp-dup", "tcp_dup_stage", source, {"dup": "tcp_dup_stage:stage_specs"}
    )
    monkeypatch.syspath_prepend(str(root))
    try:
        with pytest.raises(
            ConfigError, match=r"descriptor/sfta is provided twice: by '(tcp|tcp-dup)'.*and by '(tcp-dup|tcp)'"
        ):
            plugins.discover_stages()
    finally:
        sys.modules.pop("tcp_dup_stage", None)


def test_a_broken_plugin_names_its_distribution(tmp_path, monkeypatch):
    root = write_distribution(
        tmp_path / "broken", "tcp-broken", "tcp_broken_stage", None, {"broken": "tcp_broken_stage:stage_specs"}
    )
    monkeypatch.syspath_prepend(str(root))
    with pytest.raises(
        ConfigError, match=r"'broken = tcp_broken_stage:stage_specs' of distribution 'tcp-broken' failed to load"
    ):
        plugins.discover_stages()


def test_a_broken_plugin_stops_resolve_class_and_model_loading_with_its_name(tmp_path, monkeypatch, capsys):
    """registered_targets (behind resolve_class, GatedModel.load and Predictor.load) reports a broken entry point,
    naming it and its distribution, instead of skipping it: a model's classes are resolved against every plugin."""
    from pathlib import Path

    from tcp.online.predict import Predictor, main
    from tcp.core.plugins import resolve_class

    fixture = Path(__file__).parent / "fixtures" / "models" / "tcp.gated_model-1-predictor.npz"
    assert resolve_class("tcp.gp.exact.ExactGPRegressor", "regressor", "from_state")  # before: it resolves
    root = write_distribution(
        tmp_path / "broken", "tcp-broken", "tcp_broken_stage", None, {"broken": "tcp_broken_stage:stage_specs"}
    )
    monkeypatch.syspath_prepend(str(root))
    named = r"'broken = tcp_broken_stage:stage_specs' of distribution 'tcp-broken' failed to load"
    with pytest.raises(ConfigError, match=named):
        resolve_class("tcp.gp.exact.ExactGPRegressor", "regressor", "from_state")
    with pytest.raises(ConfigError, match=named):
        Predictor.load(fixture)
    image = tmp_path / "frame.png"
    image.write_bytes(b"")  # never read: the model is refused first
    assert main(["--model", str(fixture), str(image), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "tcp-broken" in err and "tcp_broken_stage:stage_specs" in err, err


# ---- registration refuses a stage that does not meet its kind's protocol ----------------------------

LACKING_SOURCE = '''
"""Descriptors that each lack something the Descriptor protocol declares."""

from collections import Counter
from dataclasses import dataclass

import numpy as np

from tcp.stages import StageSpec


@dataclass
class NoTransformConfig:
    _target_: str = "tcp_lacking_stage.NoTransform"


class NoTransform:
    trainable, colour, dim = False, False, 1

    def __init__(self):
        self.notes = Counter()

    def fit(self, patches, y=None):
        return self

    def feature_names(self):
        return ["x"]


def stage_specs():
    return [StageSpec("descriptor", "no_transform", NoTransformConfig, "lacks transform")]
'''


def install(tmp_path, monkeypatch, dist, module, source):
    """A throwaway distribution ``dist`` with the module ``module`` (its stage_specs the entry point)."""
    root = write_distribution(tmp_path / dist, dist, module, source, {dist: f"{module}:stage_specs"})
    monkeypatch.syspath_prepend(str(root))
    return root


@pytest.fixture
def cleanup_modules():
    names = []
    yield names
    for name in names:
        sys.modules.pop(name, None)


def test_registration_refuses_a_stage_that_lacks_a_method(tmp_path, monkeypatch, cleanup_modules):
    cleanup_modules.append("tcp_lacking_stage")
    install(tmp_path, monkeypatch, "tcp-lacking", "tcp_lacking_stage", LACKING_SOURCE)
    with pytest.raises(ConfigError) as e:
        plugins.discover_stages()
    assert str(e.value) == (
        "stage descriptor/no_transform (dist tcp-lacking): missing member 'transform' of the Descriptor protocol"
    )


def test_instantiate_refuses_a_stage_that_lacks_a_data_member(tmp_path, monkeypatch, cleanup_modules):
    # dim set by nobody: the class cannot show it (a data member may be set by __init__), the built stage must
    source = LACKING_SOURCE.replace(
        "trainable, colour, dim = False, False, 1", "trainable, colour = False, False"
    ).replace(
        '        return ["x"]\n',
        '        return ["x"]\n\n    def transform(self, patches):\n        return np.zeros((len(patches), 1))\n',
    )
    cleanup_modules.append("tcp_nodim_stage")
    install(
        tmp_path, monkeypatch, "tcp-nodim", "tcp_nodim_stage", source.replace("tcp_lacking_stage", "tcp_nodim_stage")
    )
    (r,) = [r for r in plugins.discover_stages() if r.distribution == "tcp-nodim"]  # registered: its methods are there
    with pytest.raises(ConfigError) as e:
        plugins.instantiate(OmegaConf.structured(r.spec.config))
    assert (
        str(e.value)
        == "stage descriptor/no_transform (dist tcp-nodim): missing member 'dim' of the Descriptor protocol"
    )


TRAINABLE_SOURCE = (
    LACKING_SOURCE.replace("tcp_lacking_stage", "tcp_half_trainable")
    .replace(
        "trainable, colour, dim = False, False, 1",
        "trainable, colour, dim = True, False, 1\n    fitted, fit_info, version = False, {}, ''",
    )
    .replace(
        "    def fit(self, patches, y=None):",
        "    def transform(self, patches):\n        return np.zeros((len(patches), 1))\n\n"
        "    def fit_transform_training(self, patches, y, groups=None, progress=False):\n        return self.transform(patches)\n\n"
        "    def fit(self, patches, y):",
    )
)


def test_registration_refuses_a_trainable_stage_without_its_capability(tmp_path, monkeypatch, cleanup_modules):
    cleanup_modules.append("tcp_half_trainable")
    install(tmp_path, monkeypatch, "tcp-half", "tcp_half_trainable", TRAINABLE_SOURCE)
    with pytest.raises(ConfigError) as e:
        plugins.discover_stages()
    message = str(e.value)
    assert len(message.splitlines()) == 1
    assert message.startswith("stage descriptor/no_transform (dist tcp-half): ")
    # a trainable stage meets TrainableDescriptor: a fit that takes groups= and progress=, its state
    assert "member 'fit' does not take the option groups= of the protocol (TrainableDescriptor protocol)" in message
    assert "missing member 'state_arrays' of the TrainableDescriptor protocol" in message
    assert "missing member 'load_state' of the TrainableDescriptor protocol" in message


def test_tcp_s_own_stages_and_the_plugins_meet_their_protocols():
    for r in plugins.discover_stages():  # discovery checks every class; the built default stage as well
        plugins.check_stage_object(
            r.spec.kind, plugins.instantiate(OmegaConf.structured(r.spec.config)), r.spec.name, r.distribution
        )


# ---- a new stage kind, added from inside a test -----------------------------------------------------
#
# A toy kind "postfilter" (a post-filter of predicted costs): its protocol and kit checks are defined
# here, the kind is registered with one call (tcp.core.plugins.register_kind), its one stage comes from a
# throwaway distribution like any plugin's. Nothing of tcp is edited for it. What this does NOT show: a
# run of `tcp train` using it. The experiment's flow names the kinds it calls (tnud, roi, descriptor,
# motion, regressor); a kind that takes part in the flow is wired into it there.

POSTFILTER_SOURCE = '''
"""A post-filter of predicted costs: clip them into [low, high]."""

from dataclasses import dataclass

import numpy as np

from tcp.gp.predictive import Prediction
from tcp.stages import StageSpec


@dataclass
class ClipConfig:
    _target_: str = "tcp_postfilter_stage.ClipCosts"
    low: float = 0.0
    high: float = 1.0e9


class ClipCosts:
    name = "clip"

    def __init__(self, low=0.0, high=1.0e9):
        if not float(low) < float(high):
            raise ValueError(f"postfilter.low must be below postfilter.high, got {low} and {high}")
        self.low, self.high = float(low), float(high)

    def __call__(self, pred):
        if not isinstance(pred, Prediction):
            raise ValueError(f"ClipCosts expects a tcp.gp.predictive.Prediction, got {type(pred).__name__}")
        q05 = None if pred.q05 is None else np.clip(pred.q05, self.low, self.high)
        q95 = None if pred.q95 is None else np.clip(pred.q95, self.low, self.high)
        return Prediction(mean=np.clip(pred.mean, self.low, self.high), std_f=pred.std_f, std_y=pred.std_y, q05=q05, q95=q95)


def stage_specs():
    return [StageSpec("postfilter", "clip", ClipConfig, "clip predicted costs into [low, high] (a toy kind)")]
'''


class PostFilter(Protocol):
    """The toy kind's contract: a Prediction in, a Prediction of the same points out."""

    name: str

    def __call__(self, pred: Prediction) -> Prediction: ...


def postfilter_checks(make):
    """The toy kind's kit checks (what its KindSpec names), in tcp.testing's form: [(name, check)]."""
    pred = Prediction(mean=np.array([-1.0, 0.5, 3.0]), std_f=np.full(3, 0.1), std_y=np.full(3, 0.2))

    def keeps_the_points():
        out = make()(pred)
        assert isinstance(out, Prediction) and out.mean.shape == pred.mean.shape, "a Prediction of the same points"
        assert np.all(out.std_y >= out.std_f), "std_y >= std_f"

    def is_deterministic():
        np.testing.assert_array_equal(make()(pred).mean, make()(pred).mean)

    def rejects_bad_input():
        testing.raises(ValueError, "Prediction", make(), pred.mean)

    return [
        ("keeps_the_points", keeps_the_points),
        ("is_deterministic", is_deterministic),
        ("rejects_bad_input", rejects_bad_input),
    ]


@pytest.fixture
def postfilter_kind():
    spec = plugins.register_kind(plugins.KindSpec("postfilter", "postfilter", PostFilter, check=postfilter_checks))
    yield spec
    plugins.unregister_kind("postfilter")


def test_a_new_stage_kind_end_to_end(postfilter_kind, tmp_path, monkeypatch, fresh_registration, cleanup_modules):
    from tcp.gp.exact import ExactGPConfig
    from tcp.testing.inputs import regression_problem

    cleanup_modules.append("tcp_postfilter_stage")
    install(tmp_path, monkeypatch, "tcp-postfilter", "tcp_postfilter_stage", POSTFILTER_SOURCE)
    # registered like any stage: its group in Hydra's ConfigStore, listed by `tcp plugins`
    stages = plugins.register_stages(conf_dir())
    (r,) = [r for r in stages if r.spec.kind == "postfilter"]
    assert (r.group, r.spec.name, r.distribution) == ("postfilter", "clip", "tcp-postfilter")
    assert ["postfilter", "clip", "tcp-postfilter"] in [
        row.split()[:3] for row in plugins.format_stage_table(stages).splitlines()
    ]
    # selected through Hydra: a primary config of the test's own, in the ConfigStore, picks the group's option
    # (tcp train's config is typed, tcp.core.schema.TrainConfig: a kind that joins it is a field there)
    ConfigStore.instance().store(name="toy_run", node={"defaults": [{"postfilter": "clip"}, "_self_"]})
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="toy_run", overrides=["postfilter.high=1.5"])
    # built by the one instantiate (its options checked against its config), checked by the kit
    assert cfg.postfilter == {"_target_": "tcp_postfilter_stage.ClipCosts", "low": 0.0, "high": 1.5}
    clip = plugins.instantiate(cfg.postfilter)
    with pytest.raises(ConfigError, match=r"unknown option\(s\) \['hihg'\] of postfilter stage"):
        plugins.instantiate({**OmegaConf.to_container(cfg.postfilter), "hihg": 1.0})
    testing.check_stage(r)
    assert [name for name, _ in testing.stage_checks(r)][-3:] == [
        "keeps_the_points",
        "is_deterministic",
        "rejects_bad_input",
    ]
    # run on the predicted costs of a fitted regressor (an exact GP, built through the registry too)
    X, y, X_new = regression_problem()
    gp = plugins.instantiate(OmegaConf.structured(ExactGPConfig)).fit(X, y + 0.5)
    pred = gp.predict(np.concatenate([X, X_new]))
    out = clip(pred)
    np.testing.assert_array_equal(out.mean, np.clip(pred.mean, 0.0, 1.5))
    assert (pred.mean < 0).any() and (pred.mean > 1.5).any(), "the fixture should predict costs outside [0, 1.5]"
    assert out.mean.min() == 0.0 and out.mean.max() == 1.5 and np.all(out.q05 <= out.q95)


def test_a_kind_without_its_protocol_member_is_refused_too(postfilter_kind, tmp_path, monkeypatch, cleanup_modules):
    cleanup_modules.append("tcp_postfilter_stage")
    install(
        tmp_path,
        monkeypatch,
        "tcp-postfilter",
        "tcp_postfilter_stage",
        POSTFILTER_SOURCE.replace("    def __call__(self, pred):", "    def apply(self, pred):"),
    )
    with pytest.raises(
        ConfigError,
        match=r"^stage postfilter/clip \(dist tcp-postfilter\): missing member '__call__' "
        r"of the PostFilter protocol$",
    ):
        plugins.discover_stages()
