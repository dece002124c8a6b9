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

from tcp.errors import InputError
from tcp.model.gated import FORMAT, FORMAT_VERSION, READABLE_VERSIONS, GatedModel, format_version
from tcp.online.predict import Predictor, read_model_document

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
            np.testing.assert_allclose(getattr(pred, f), expected[name][f], rtol=1e-10, atol=1e-12, err_msg=f"{name}.{f}")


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


@pytest.mark.parametrize("fmt, message", [
    (f"tcp.gated_model/{FORMAT_VERSION + 1}",
     rf"model format version {FORMAT_VERSION + 1} \(tcp.gated_model/{FORMAT_VERSION + 1}, written by tcp 7.0.0\) is newer "
     rf"than this tcp .* reads \(format version {FORMAT_VERSION}, {FORMAT}"),
    ("tcp.gated_model/0", rf"model format version 0 .* is older than this tcp .* reads \(format version {FORMAT_VERSION}"),
    ("tcp.gated_model", r"not a tcp model file: format 'tcp.gated_model', expected 'tcp.gated_model/<version>'"),
    ("sklearn-pickle/1", r"not a tcp model file: format 'sklearn-pickle/1'"),
    (None, r"not a tcp model file: format None"),
])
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


@pytest.mark.parametrize("number", ["\u00b2", "\u0661", "\uff11"], ids=["superscript-two", "arabic-indic-one", "fullwidth-one"])
def test_a_format_version_of_non_ascii_digits_is_not_a_tcp_model(number, tmp_path):
    """``"²".isdigit()`` holds and ``int("²")`` raises; ``int("١")`` is 1: only ASCII digits make a version."""
    fmt = f"tcp.gated_model/{number}"
    bad = _with_format(GATED[0], tmp_path / "model.npz", fmt)
    for load in (GatedModel.load, Predictor.load, read_model_document):
        with pytest.raises(InputError, match=rf"not a tcp model file: format '{fmt}', expected 'tcp.gated_model/<version>' "
                                             rf"\(this tcp .* reads {FORMAT}\)") as e:
            load(bad)
        assert str(e.value).startswith(str(bad)) and "\n" not in str(e.value)
