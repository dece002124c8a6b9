"""A versioned model format: model files written by earlier tcps still load and predict as they did.

``tests/fixtures/models`` holds files written by the tcp of each format version
(``tests/fixtures/make_models.py``, run with that tcp), with the predictions that tcp made; this tcp must
read each readable version and give the same numbers. A file of a version it does not read gets one line
naming both versions.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from tcp.core.errors import InputError
from tcp.model.gated import FORMAT, FORMAT_VERSION, READABLE_VERSIONS, GatedModel, format_version
from tcp.online.model_file import read_model_document
from tcp.online.predict import Predictor

FIXTURES = Path(__file__).parent / "fixtures" / "models"
sys.path.insert(0, str(FIXTURES.parent))
import make_models  # noqa: E402  (the fixtures' own generator: synthetic_image)

GATED = sorted(FIXTURES.glob("*-gated.npz"))
PREDICTOR = sorted(FIXTURES.glob("*-predictor.npz"))


def test_every_readable_version_has_fixtures_and_they_are_small():
    versions = {format_version(read_model_document(p), p) for p in GATED + PREDICTOR}
    assert versions == set(READABLE_VERSIONS) and FORMAT_VERSION in versions
    assert sum(p.stat().st_size for p in FIXTURES.iterdir()) < 200_000


@pytest.mark.parametrize("path", GATED, ids=lambda p: p.name)
def test_a_gated_model_of_an_earlier_tcp_predicts_as_it_did(path):
    expected = json.loads(path.with_suffix(".json").read_text())
    model = GatedModel.load(path)
    X, lab = np.array(expected["X"]), np.array(expected["non_uniform"])
    assert model.meta == {"note": "tests/fixtures/make_models.py", "gate": 0.4}
    for name, pred in (("gated", model.predict(X, lab)), ("pooled", model.predict_pooled(X))):
        for f in ("mean", "std_f", "std_y"):
            np.testing.assert_allclose(
                getattr(pred, f), expected[name][f], rtol=1e-10, atol=1e-12, err_msg=f"{name}.{f}"
            )


@pytest.mark.parametrize("path", PREDICTOR, ids=lambda p: p.name)
def test_a_trained_model_of_an_earlier_tcp_predicts_an_image_as_it_did(path):
    expected = json.loads(path.with_suffix(".json").read_text())
    frame = Predictor.load(path)(make_models.synthetic_image())
    np.testing.assert_array_equal(frame.non_uniform, expected["non_uniform"])
    for f in ("mean", "std", "std_f", "q05", "q95"):
        np.testing.assert_allclose(getattr(frame, f), expected[f], rtol=1e-10, atol=1e-12, err_msg=f)
    assert frame.mean[0] != frame.mean[1]  # two ROIs, two predictions: the check sees the features


def _with_format(src, dst, fmt):
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    doc = json.loads(str(arrays["__meta__"][()]))
    doc["format"], doc["tcp_version"] = fmt, "7.0.0"
    arrays["__meta__"] = np.array(json.dumps(doc))
    with open(dst, "wb") as f:
        np.savez(f, **arrays)
    return dst


@pytest.mark.parametrize(
    "fmt, message",
    [
        (
            f"tcp.gated_model/{FORMAT_VERSION + 1}",
            rf"model format version {FORMAT_VERSION + 1} \(tcp.gated_model/{FORMAT_VERSION + 1}, written by tcp 7.0.0\) is newer "
            rf"than this tcp .* reads \(format version {FORMAT_VERSION}, {FORMAT}",
        ),
        (
            "tcp.gated_model/0",
            rf"model format version 0 .* is older than this tcp .* reads \(format version {FORMAT_VERSION}",
        ),
        ("tcp.gated_model", r"not a tcp model file: format 'tcp.gated_model', expected 'tcp.gated_model/<version>'"),
        ("sklearn-pickle/1", r"not a tcp model file: format 'sklearn-pickle/1'"),
        (None, r"not a tcp model file: format None"),
    ],
)
def test_a_model_of_a_version_this_tcp_does_not_read_is_one_line_naming_both(fmt, message, tmp_path):
    bad = _with_format(GATED[0], tmp_path / "model.npz", fmt)
    for load in (GatedModel.load, Predictor.load, read_model_document):
        with pytest.raises(InputError, match=message) as e:
            load(bad)
        assert str(e.value).startswith(str(bad)) and "\n" not in str(e.value)


def test_what_this_tcp_writes_is_its_format_version(tmp_path):
    model = GatedModel.load(GATED[-1])
    model.regressor_factory = None
    path = model.save(tmp_path / "again.npz")
    assert read_model_document(path)["format"] == FORMAT == f"tcp.gated_model/{FORMAT_VERSION}"


@pytest.mark.parametrize(
    "number", ["\u00b2", "\u0661", "\uff11"], ids=["superscript-two", "arabic-indic-one", "fullwidth-one"]
)
def test_a_format_version_of_non_ascii_digits_is_not_a_tcp_model(number, tmp_path):
    """``"²".isdigit()`` holds and ``int("²")`` raises; ``int("١")`` is 1: only ASCII digits make a version."""
    fmt = f"tcp.gated_model/{number}"
    bad = _with_format(GATED[0], tmp_path / "model.npz", fmt)
    for load in (GatedModel.load, Predictor.load, read_model_document):
        with pytest.raises(
            InputError,
            match=rf"not a tcp model file: format '{fmt}', expected 'tcp.gated_model/<version>' "
            rf"\(this tcp .* reads {FORMAT}\)",
        ) as e:
            load(bad)
        assert str(e.value).startswith(str(bad)) and "\n" not in str(e.value)


LOGGED = Path(__file__).parent / "fixtures" / "logged_models" / "pre-package-move"


def test_a_pyfunc_model_logged_before_the_package_move_loads_and_predicts_as_it_did():
    """An MLflow pyfunc model logged by the tcp of before the package move (commit 2820f5d, written by
    ``tests/fixtures/make_logged_model.py``): its code file imports ``tcp.serving.TcpCostModel`` and it
    serves the predictor fixture, so it must give that fixture's numbers through the old path."""
    import cv2
    import mlflow
    import pandas as pd

    from tcp.online.serving import CODE_FILE, LEGACY_MODEL_CODES, MODEL_CODE, encode_image

    code = (LOGGED / CODE_FILE).read_text()
    assert code in LEGACY_MODEL_CODES and code != MODEL_CODE and "from tcp.serving import TcpCostModel" in code
    (npz,) = PREDICTOR
    expected = json.loads(npz.with_suffix(".json").read_text())
    ok, png = cv2.imencode(".png", cv2.cvtColor(make_models.synthetic_image(), cv2.COLOR_RGB2BGR))
    assert ok
    out = mlflow.pyfunc.load_model(str(LOGGED)).predict(pd.DataFrame({"image": [encode_image(png.tobytes())]}))
    assert list(out["side"]) == ["left", "right"]
    np.testing.assert_array_equal(out["non_uniform"].to_numpy(), expected["non_uniform"])
    for f in ("mean", "std", "std_f", "q05", "q95"):
        np.testing.assert_allclose(out[f].to_numpy(float), expected[f], rtol=1e-10, atol=1e-12, err_msg=f)


def test_an_edited_legacy_code_file_is_still_refused(tmp_path):
    """Accepting the old code file is byte for byte: one changed character is refused, as before."""
    import shutil

    import mlflow

    from tcp.online.serving import CODE_FILE

    folder = tmp_path / "model"
    shutil.copytree(LOGGED, folder)
    (folder / CODE_FILE).write_text(
        (folder / CODE_FILE).read_text().replace("tcp traversability", "tcp  traversability")
    )
    with pytest.raises(InputError, match="code file has SHA-256"):
        mlflow.pyfunc.load_model(str(folder))
