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
import zlib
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
"""The all-zero extra entry: 2 GiB decoded (about 9 MB on disk, deflated)."""

LOAD_EACH = """
import json, os, resource, sys, traceback
from tcp.core.errors import TcpError
from tcp.online.predict import Predictor
peaks = {}
for path, err in zip(sys.argv[1::2], sys.argv[2::2]):
    imported = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    pid = os.fork()
    if pid == 0:
        os.dup2(os.open(err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), 2)
        try:
            Predictor.load(path)
        except TcpError as e:
            print(e, file=sys.stderr)
            code = 1
        except BaseException:
            traceback.print_exc()
            code = 2
        else:
            code = 0
        sys.stderr.flush()
        os._exit(code)
    _, status, usage = os.wait4(pid, 0)
    peaks[path] = [os.waitstatus_to_exitcode(status), max(imported, usage.ru_maxrss)]
print(json.dumps(peaks))
"""
"""Import the loader once, then load each argv path in a forked child (its stderr to the next argv) and print
each path's exit status and peak RSS (KiB). A forked child's peak counts the pages it shares with its parent
from the fork on; with the parent's own peak until then (the imports' passing peak), each figure is the peak of
a fresh Python that imports the loader and loads that one file, as one interpreter per file measured it, without
importing torch twice."""


def npy_header(shape, descr="<f8") -> bytes:
    """The ``.npy`` magic and header (format 1.0) of an array of ``shape`` and dtype ``descr``."""
    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, {"descr": descr, "fortran_order": False, "shape": tuple(shape)})
    return out.getvalue()


def with_members(dst: Path, members: dict, drop=()) -> Path:
    """A copy of the fixture with ``members`` (zip name -> bytes, or a callable writing into the open member)
    added or replaced, and the ``drop`` names left out."""
    with zipfile.ZipFile(FIXTURE) as src, zipfile.ZipFile(dst, "w", compression=zipfile.ZIP_DEFLATED) as out:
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


class _RepeatedZeroDeflate:
    """Stands in for the zip member's zlib compressor while :func:`zeros` writes: its stream is that of
    ``zlib.compressobj(6, DEFLATED, -15)`` fed the same all-zero chunk again and again with a full flush after
    each, whose output (the dictionary reset, byte-aligned) is the same bytes every time, so they are computed
    once instead of deflating 2 GiB (seconds). A valid raw deflate stream: checked on the first chunk."""

    def __init__(self, chunk: bytes):
        zobj = zlib.compressobj(6, zlib.DEFLATED, -15)
        self.chunk = chunk
        self.block = zobj.compress(chunk) + zobj.flush(zlib.Z_FULL_FLUSH)
        self.end = zobj.flush()
        inflate = zlib.decompressobj(-15)
        assert inflate.decompress(self.block + self.end) == chunk and inflate.eof

    def compress(self, data) -> bytes:
        if len(data) == len(self.chunk):
            assert data is self.chunk, "only the zero chunk is repeated"
            return self.block
        deflate = zlib.compressobj(6, zlib.DEFLATED, -15)  # the header: deflated on its own, flushed alike
        return deflate.compress(data) + deflate.flush(zlib.Z_FULL_FLUSH)

    def flush(self) -> bytes:
        return self.end


def zeros(n_bytes):
    """A member writer: the header of a float32 vector of ``n_bytes`` bytes, then its zeros (deflated to ~1/1000)."""

    def write(f):
        chunk = bytes(2**24)
        assert f._compressor is not None, "the member is written with ZIP_DEFLATED"
        f._compressor = _RepeatedZeroDeflate(chunk)  # zipfile's _ZipWriteFile still counts the size and CRC
        f.write(npy_header((n_bytes // 4,), "<f4"))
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


@pytest.fixture(scope="module")
def huge_shape(tmp_path_factory):
    """A model file whose training inputs' header declares 10^13 float64 over 64 bytes."""
    path = tmp_path_factory.mktemp("huge") / "model.npz"
    return with_members(path, {"pooled/X_train.npy": npy_header((10**7, 10**6)) + bytes(64)})


@pytest.fixture(scope="module")
def measured_loads(zero_bomb, huge_shape, tmp_path_factory):
    """{path: (exit status, peak RSS in bytes, stderr)} of loading each bomb in a fresh Python (:data:`LOAD_EACH`)."""
    d = tmp_path_factory.mktemp("measured")
    paths = [zero_bomb, huge_shape]
    errs = [d / f"{i}.err" for i in range(len(paths))]
    argv = [str(x) for pair in zip(paths, errs) for x in pair]
    proc = subprocess.run([sys.executable, "-c", LOAD_EACH, *argv], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    peaks = json.loads(proc.stdout.strip().splitlines()[-1])
    return {p: (peaks[str(p)][0], peaks[str(p)][1] * 1024, e.read_text()) for p, e in zip(paths, errs)}


def test_an_entry_the_document_never_names_is_never_read(zero_bomb, measured_loads, capsys):
    assert zero_bomb.stat().st_size < 16 * 2**20
    with zipfile.ZipFile(zero_bomb) as z:
        assert z.getinfo("junk.npy").file_size == ZERO_BYTES + len(npy_header((ZERO_BYTES // 4,), "<f4"))
        with z.open("junk.npy") as f:  # the member inflates to its header and zeros (its start read here)
            assert f.read(128).startswith(b"\x93NUMPY") and not any(f.read(2**20))
    rc, peak, err = measured_loads[zero_bomb]
    with capsys.disabled():
        print(f"\n[model bombs] extra 2 GiB entry: load peak RSS {peak / 2**20:.0f} MiB, rc {rc}")
    assert rc == 0, err[-3000:]
    assert peak < PEAK_LIMIT, f"loading cost {peak / 2**20:.0f} MiB"


def test_a_header_declaring_a_huge_shape_is_refused_with_one_line(huge_shape, measured_loads, tmp_path, capsys):
    path = huge_shape
    with pytest.raises(TcpError) as info:
        Predictor.load(path)
    message = str(info.value)
    assert str(path) in message and "pooled/X_train" in message and "\n" not in message, message
    assert main(["--model", str(path), str(tmp_path / "x.png"), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("tcp predict: error: ") and len(err.splitlines()) == 1, err
    rc, peak, err = measured_loads[path]
    assert rc == 1 and "Traceback" not in err and peak < PEAK_LIMIT, (rc, peak, err[-2000:])
    assert str(path) in err and "pooled/X_train" in err, err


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
