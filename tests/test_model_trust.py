"""Only registered code runs (issue 12, defect 1): a model file chooses no code.

Each test crafts a model file from a real one (the predictor fixture of ``tests/fixtures/models``, as
``tcp train`` saves a model) by editing the JSON document inside ``model.npz``; the payload would create
a file if it ran. Loading must refuse it with one line naming the refused target or key and the file,
and the file must not exist afterwards.
"""

import shutil
from pathlib import Path

import pytest

from tcp.core.errors import TcpError
from tcp.online.predict import Predictor, main
from tcp.online.serving import load_predictor
from tests.helpers import rewrite_model

FIXTURE = Path(__file__).parent / "fixtures" / "models" / "tcp.gated_model-1-predictor.npz"


def writer(marker):
    """A node that writes ``marker`` when Hydra instantiates it (numpy.save appends .npy)."""
    return {"_target_": "numpy.save", "file": str(marker), "arr": [1, 2, 3]}


def _set(doc, dotted, value):
    node = doc
    *head, last = dotted.split(".")
    for k in head:
        node = node[k]
    node[last] = value


# each case: (edit of the document given the marker path, text the error must contain)
CASES = {
    "top_level_foreign_target": (lambda doc, m: _set(doc, "meta.stages.descriptor", writer(m)), "numpy.save"),
    "nested_node_target": (lambda doc, m: _set(doc, "meta.stages.descriptor.thresholds", writer(m)), "numpy.save"),
    "target_inside_a_list": (lambda doc, m: _set(doc, "meta.stages.tnud.scales", [1.0, writer(m)]), "numpy.save"),
    "partial": (
        lambda doc, m: _set(doc, "meta.stages.descriptor.thresholds", {**writer(m), "_partial_": False}),
        "_partial_",
    ),
    "args": (
        lambda doc, m: _set(
            doc, "meta.stages.descriptor.thresholds", {"_target_": "numpy.save", "_args_": [str(m), [1, 2, 3]]}
        ),
        "_args_",
    ),
    "recursive": (
        lambda doc, m: _set(
            doc, "meta.stages.roi", {**doc["meta"]["stages"]["roi"], "_recursive_": True, "far": writer(m)}
        ),
        "_recursive_",
    ),
    "convert": (
        lambda doc, m: _set(doc, "meta.stages.descriptor.thresholds", {**writer(m), "_convert_": "all"}),
        "_convert_",
    ),
    "tcp_internal_function": (
        lambda doc, m: _set(
            doc,
            "meta.stages.descriptor.thresholds",
            {"_target_": "tcp.core.io.write_text_atomic", "path": str(m), "text": "ran"},
        ),
        "tcp.core.io.write_text_atomic",
    ),
    "tcp_internal_function_as_stage": (
        lambda doc, m: _set(
            doc, "meta.stages.roi", {"_target_": "tcp.core.io.write_text_atomic", "path": str(m), "text": "ran"}
        ),
        "tcp.core.io.write_text_atomic",
    ),
    "unknown_config_key": (lambda doc, m: _set(doc, "meta.stages.descriptor.bogus_key", writer(m)), "bogus_key"),
    "pathlib_write_text": (
        lambda doc, m: _set(
            doc,
            "meta.stages.descriptor.thresholds",
            {
                "_target_": "pathlib.Path.write_text",
                "self": {"_target_": "pathlib.Path", "_args_": [str(m)]},
                "data": "ran",
            },
        ),
        "pathlib.Path.write_text",
    ),
}


def _written(marker: Path) -> list:
    return [p for p in (marker, marker.with_name(marker.name + ".npy")) if p.exists()]


def load_error(load, path):
    """The exception ``load(path)`` raises (None when it raises none)."""
    try:
        load(path)
    except Exception as e:  # checked by the caller, after the payload's file
        return e
    return None


@pytest.mark.parametrize("case", list(CASES))
def test_a_crafted_model_file_runs_nothing_and_the_error_names_the_target(case, tmp_path):
    edit, named = CASES[case]
    marker = tmp_path / "payload-ran"
    crafted = rewrite_model(FIXTURE, tmp_path / "model.npz", lambda doc: edit(doc, marker))
    error = load_error(Predictor.load, crafted)
    assert not _written(marker), f"the payload ran: {_written(marker)}"
    assert isinstance(error, TcpError), repr(error)
    message = str(error)
    assert named in message and str(crafted) in message and "\n" not in message, message


def test_tcp_predict_refuses_the_crafted_model_with_one_line(tmp_path, capsys):
    marker = tmp_path / "payload-ran"
    crafted = rewrite_model(
        FIXTURE, tmp_path / "model.npz", lambda doc: _set(doc, "meta.stages.descriptor.thresholds", writer(marker))
    )
    image = tmp_path / "x.png"
    image.write_bytes(b"")
    assert main(["--model", str(crafted), str(image), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert not _written(marker)
    assert err.startswith("tcp predict: error: ") and "numpy.save" in err and len(err.splitlines()) == 1, err


def test_the_served_model_loader_refuses_the_crafted_model(tmp_path):
    marker = tmp_path / "payload-ran"
    crafted = rewrite_model(
        FIXTURE, tmp_path / "model.npz", lambda doc: _set(doc, "meta.stages.tnud.scales", [writer(marker)])
    )
    error = load_error(load_predictor, crafted)
    assert not _written(marker), f"the payload ran: {_written(marker)}"
    assert isinstance(error, TcpError) and "numpy.save" in str(error), repr(error)


@pytest.mark.parametrize(
    "dotted, kind, required",
    [
        ("tcp.core.io.write_text_atomic", "regressor", "from_state"),
        ("tcp.stages.regressor.ScaledKernel", "kernel", "build"),  # tcp's base class, not a registered kernel
        ("tcp.gp.kernels.ScaledKernel", "kernel", "build"),  # ... nor where it lives now
        ("tcp.model.GatedModel", "regressor", "load"),
    ],
)
def test_resolve_class_takes_only_registered_targets(dotted, kind, required):
    from tcp.core.plugins import resolve_class

    with pytest.raises(ValueError, match=rf"{dotted}.*not a registered {kind}"):
        resolve_class(dotted, kind, required)


def test_a_regressor_state_with_an_unknown_config_key_is_refused(tmp_path):
    crafted = rewrite_model(
        FIXTURE, tmp_path / "model.npz", lambda doc: doc["regressors"]["pooled"]["state"]["config"].update(bogus_key=1)
    )
    with pytest.raises(TcpError, match=r"bogus_key.*allowed"):
        Predictor.load(crafted)


def test_the_unmodified_fixture_loads(tmp_path):
    """The positive control: the file the crafted ones are made from loads and predicts."""
    copy = shutil.copy(FIXTURE, tmp_path / "model.npz")
    predictor = Predictor.load(copy)
    assert predictor.stages["descriptor"].dim > 0


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda doc: doc["meta"]["regressor"].update(kernel={"_target_": "numpy.save", "file": "x", "arr": [1]}),
            r"meta.regressor.kernel._target_ 'numpy.save' is not a registered regressor/kernel stage",
        ),
        (
            lambda doc: doc["meta"]["regressor"]["kernel"].update(_partial_=True),
            r"meta.regressor.kernel: the key _partial_",
        ),
        (
            lambda doc: doc["regressors"]["uniform"]["state"]["kernel"].update(
                {"class": "tcp.stages.regressor.ScaledKernel"}
            ),
            r"regressors.uniform.state.kernel: class 'tcp.stages.regressor.ScaledKernel' is not a registered kernel stage",
        ),
        (
            lambda doc: doc["regressors"]["pooled"]["state"]["kernel"]["config"].update(nu=0.5),
            r"regressors.pooled.state.kernel: unknown option\(s\) \['nu'\] of kernel stage .*RbfKernel; allowed: \['ard'\]",
        ),
        (
            lambda doc: doc["regressors"]["pooled"]["state"]["info"].update(x={"_target_": "os.system"}),
            r"regressors.pooled.state.info.x: the _target_ 'os.system' is refused",
        ),
        (
            lambda doc: doc["meta"].update(extra=[{"_target_": "os.system"}]),
            r"meta.extra\[0\]: the _target_ 'os.system'",
        ),
        (
            lambda doc: doc["meta"]["stages"].update(planner={"_target_": "os.system"}),
            r"meta.stages.planner: unknown stage kind",
        ),
        (
            lambda doc: doc["meta"]["stages"]["descriptor"].update(thresholds="${oc.decode:'{_target_: os.system}'}"),
            r"meta.stages.descriptor.thresholds: the interpolation .*oc.decode.* is refused",
        ),
        (
            lambda doc: doc["meta"]["stages"]["tnud"].update(scales=["${oc.env:HOME}"]),
            r"meta.stages.tnud.scales\[0\]: the interpolation '\$\{oc.env:HOME\}' is refused",
        ),
    ],
    ids=[
        "kernel-target",
        "kernel-partial",
        "state-kernel-class",
        "state-kernel-option",
        "state-info-target",
        "meta-list-target",
        "unknown-kind",
        "interpolation-decode",
        "interpolation-env",
    ],
)
def test_every_node_of_the_document_is_checked(edit, message, tmp_path):
    crafted = rewrite_model(FIXTURE, tmp_path / "model.npz", edit)
    with pytest.raises(TcpError, match=message):
        Predictor.load(crafted)


def test_gated_model_load_checks_its_regressors_before_importing_them(tmp_path):
    from tcp.model.gated import GatedModel

    crafted = rewrite_model(
        FIXTURE,
        tmp_path / "model.npz",
        lambda doc: doc["regressors"]["pooled"].update({"class": "tcp.core.io.write_text_atomic"}),
    )
    with pytest.raises(
        TcpError,
        match=r"regressors.pooled: class 'tcp.core.io.write_text_atomic' is not a registered "
        r"regressor stage; registered: \['tcp.gp.exact.ExactGPRegressor'",
    ):
        GatedModel.load(crafted)


def test_training_builds_only_checked_nodes():
    """plugins.instantiate, the one call site of Hydra's instantiate, checks every node (kind found from its target)."""
    from omegaconf import OmegaConf

    from tcp.core import plugins
    from tcp.core.errors import ConfigError

    node = OmegaConf.create(
        {
            "_target_": "tcp.gp.exact.ExactGPRegressor",
            "max_iter": 5,
            "kernel": {"_target_": "tcp.gp.kernels.RbfKernel", "ard": False},
        }
    )
    assert type(plugins.instantiate(node)).__name__ == "ExactGPRegressor"
    node.kernel["_args_"] = [1]
    with pytest.raises(ConfigError, match=r"config: regressor.kernel: the key _args_ is refused"):
        plugins.instantiate(node)
    with pytest.raises(
        ConfigError,
        match=r"could not build stage tcp.core.io.write_text_atomic: it is not the _target_ "
        r"of any registered stage",
    ):
        plugins.instantiate(OmegaConf.create({"_target_": "tcp.core.io.write_text_atomic", "path": "x", "text": ""}))
