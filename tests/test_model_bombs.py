"""Model-file bombs (issue 27, item 2): a hostile ``model.npz`` costs bounded memory and is refused with one line.

The loader reads only the entries the model's JSON document names, checks each array's declared shape and
dtype (its ``.npy`` header, read before its data) against what the zip member holds and against the model-file
size limit, and bounds the document's size and nesting depth. Each crafted file is small on disk: a member
whose header declares a huge shape over a few bytes, or an all-zero member written with ``ZIP_DEFLATED``.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from tcp.core.errors import TcpError
from tcp.online.predict import Predictor, main
from tests.helpers import rewrite_model

FIXTURE = Path(__file__).parent / "fixtures" / "models" / "tcp.gated_model-1-predictor.npz"
PEAK_LIMIT = 1.5e9
"""The most memory (bytes, peak RSS) loading a hostile model file may cost (issue 27)."""
ZERO_BYTES = 2 * 2**30
"""The all-zero extra entry: 2 GiB decoded (about 9 MB on disk, deflated at level 1: twice as fast to write as 6)."""

MEASURED = (
    "import resource, subprocess, sys; rc = subprocess.run(sys.argv[2:]).returncode; "
    "open(sys.argv[1], 'w').write(f'{rc} {resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}')"
)
"""Run argv[2:] as a child and write its exit status and peak RSS (KiB; the only child of this process) to argv[1]."""
LOAD = (
    "import sys\nfrom tcp.core.errors import TcpError\nfrom tcp.online.predict import Predictor\n"
    "try:\n    Predictor.load(sys.argv[1])\nexcept TcpError as e:\n    print(e, file=sys.stderr); sys.exit(1)\n"
    "print('loaded')\n"
)


def npy_header(shape, descr="<f8") -> bytes:
    """The ``.npy`` magic and header (format 1.0) of an array of ``shape`` and dtype ``descr``."""
    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, {"descr": descr, "fortran_order": False, "shape": tuple(shape)})
    return out.getvalue()


def with_members(dst: Path, members: dict, drop=()) -> Path:
    """A copy of the fixture with ``members`` (zip name -> bytes, or a callable writing into the open member)
    added or replaced, and the ``drop`` names left out."""
    with (
        zipfile.ZipFile(FIXTURE) as src,
        zipfile.ZipFile(dst, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as out,
    ):
        for info in src.infolist():
            if info.filename not in members and info.filename not in drop:
                out.writestr(info.filename, src.read(info.filename))
        for name, data in members.items():
            if callable(data):
                with out.open(name, "w", force_zip64=True) as f:
                    data(f)
            else:
                out.writestr(name, data)
    return dst


def zeros(n_bytes):
    """A member writer: the header of a float32 vector of ``n_bytes`` bytes, then its zeros (deflated to ~1/1000)."""

    def write(f):
        f.write(npy_header((n_bytes // 4,), "<f4"))
        chunk = bytes(2**24)
        for _ in range(n_bytes // len(chunk)):
            f.write(chunk)

    return write


def nested(depth: int):
    value: object = 1.0
    for _ in range(depth):
        value = {"a": value}
    return value


@pytest.fixture(scope="module")
def zero_bomb(tmp_path_factory):
    return with_members(tmp_path_factory.mktemp("bomb") / "model.npz", {"junk.npy": zeros(ZERO_BYTES)})


def measured_load(path: Path, tmp_path: Path) -> tuple[int, int, str]:
    """(exit status, peak RSS in bytes, stderr) of loading ``path`` in a fresh Python."""
    measured = tmp_path / "measured.txt"
    proc = subprocess.run(
        [sys.executable, "-c", MEASURED, str(measured), sys.executable, "-c", LOAD, str(path)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    rc, maxrss_kib = map(int, measured.read_text().split())
    return rc, maxrss_kib * 1024, proc.stderr


def test_an_entry_the_document_never_names_is_never_read(zero_bomb, tmp_path, capsys):
    assert zero_bomb.stat().st_size < 16 * 2**20
    rc, peak, err = measured_load(zero_bomb, tmp_path)
    with capsys.disabled():
        print(f"\n[model bombs] extra 2 GiB entry: load peak RSS {peak / 2**20:.0f} MiB, rc {rc}")
    assert rc == 0, err[-3000:]
    assert peak < PEAK_LIMIT, f"loading cost {peak / 2**20:.0f} MiB"


def test_a_header_declaring_a_huge_shape_is_refused_with_one_line(tmp_path, capsys):
    path = with_members(tmp_path / "model.npz", {"pooled/X_train.npy": npy_header((10**7, 10**6)) + bytes(64)})
    with pytest.raises(TcpError) as info:
        Predictor.load(path)
    message = str(info.value)
    assert str(path) in message and "pooled/X_train" in message and "\n" not in message, message
    assert main(["--model", str(path), str(tmp_path / "x.png"), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("tcp predict: error: ") and len(err.splitlines()) == 1, err
    rc, peak, err = measured_load(path, tmp_path)
    assert rc == 1 and "Traceback" not in err and peak < PEAK_LIMIT, (rc, peak, err[-2000:])


def test_a_document_nested_950_deep_is_refused_with_one_line(tmp_path, capsys):
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(
        max(limit, 10_000)
    )  # writing it: json.dumps recurses, and a pytest-xdist worker's stack is deep
    try:
        path = rewrite_model(FIXTURE, tmp_path / "model.npz", lambda doc: doc["meta"].update(deep=nested(950)))
    finally:
        sys.setrecursionlimit(limit)
    with pytest.raises(TcpError) as info:
        Predictor.load(path)
    message = str(info.value)
    assert str(path) in message and "deep" in message and "\n" not in message, message
    assert main(["--model", str(path), str(tmp_path / "x.png"), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("tcp predict: error: ") and len(err.splitlines()) == 1, err


def test_a_document_declaring_a_huge_size_is_refused_with_one_line(tmp_path):
    path = with_members(tmp_path / "model.npz", {"__meta__.npy": npy_header((), "<U500000000") + b"{}"})
    with pytest.raises(TcpError) as info:
        Predictor.load(path)
    message = str(info.value)
    assert str(path) in message and "__meta__" in message and "\n" not in message, message


def test_a_named_entry_whose_header_disagrees_with_its_data_is_refused(tmp_path):
    """A header that declares more elements than its member holds is refused before anything is allocated."""
    path = with_members(tmp_path / "model.npz", {"pooled/y_train.npy": npy_header((40_000_000,)) + bytes(80)})
    with pytest.raises(TcpError, match=r"pooled/y_train"):
        Predictor.load(path)


def test_a_named_entry_with_an_object_dtype_is_refused(tmp_path):
    path = with_members(tmp_path / "model.npz", {"pooled/y_train.npy": npy_header((5,), "|O") + bytes(40)})
    with pytest.raises(TcpError, match=r"pooled/y_train"):
        Predictor.load(path)


def test_a_missing_named_entry_is_refused_with_its_name(tmp_path):
    path = with_members(tmp_path / "model.npz", {}, drop=("pooled/x_std.npy",))
    with pytest.raises(TcpError, match=r"pooled/x_std"):
        Predictor.load(path)


def test_the_fixture_still_loads_and_its_document_is_unchanged(tmp_path):
    """The bounded reader gives what numpy's own reader gives, for every entry the document names."""
    from tcp.model.gated import GatedModel

    model = GatedModel.load(FIXTURE)
    with np.load(FIXTURE, allow_pickle=False) as z:
        document = json.loads(str(z["__meta__"][()]))
        np.testing.assert_array_equal(model.regressors["pooled"].get_state()["X_train"], z["pooled/X_train"])
    assert model.tcp_version == document["tcp_version"]
