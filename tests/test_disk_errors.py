"""Full disks and read-only folders (issue 27, item 4): the CLI answers one line naming the path and the cause
(the OS's words), exit status 1, no traceback, and nothing half-written is left.

The tests run as root, where ``chmod 0o555`` does not stop a write, and mount nothing: :func:`refuse_writes`
makes every write under one folder fail as the kernel would (ENOSPC at the write itself, after the file was
created; EROFS, EACCES at the open or mkdir; OpenCV's ``imwrite`` answering False, as it does on a full disk).
"""

import errno
import io
import os
import re

import cv2
import pytest

from tcp.cli import main
from tcp.data.runlog import read_runlog

pytestmark = pytest.mark.slow  # tcp predict with the trained model, tcp simulate


def refuse_writes(monkeypatch, folder, err):
    """Make writing anything under ``folder`` fail with ``err`` (an errno), at the calls the kernel would fail."""
    folder = os.path.realpath(folder)

    def inside(path):
        if not isinstance(path, (str, bytes, os.PathLike)):
            return False  # a file descriptor
        p = os.path.realpath(os.fsdecode(path))
        return p == folder or p.startswith(folder + os.sep)

    def failure(path=None):
        return OSError(err, os.strerror(err)) if path is None else OSError(err, os.strerror(err), os.fsdecode(path))

    real_io_open, real_os_open, real_mkdir, real_imwrite = io.open, os.open, os.mkdir, cv2.imwrite

    def fake_io_open(file, mode="r", *args, **kwargs):
        if inside(file) and any(c in mode for c in "wax+"):
            # a full disk fails the write (no file named); a read-only or forbidden folder the open
            raise failure() if err in (errno.ENOSPC, errno.EDQUOT) else failure(file)
        return real_io_open(file, mode, *args, **kwargs)

    def fake_os_open(path, flags, *args, **kwargs):
        if inside(path) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT) and err not in (errno.ENOSPC, errno.EDQUOT):
            raise failure(path)
        return real_os_open(path, flags, *args, **kwargs)

    def fake_mkdir(path, *args, **kwargs):
        if inside(path) and not os.path.exists(path) and err not in (errno.ENOSPC, errno.EDQUOT):
            raise failure(path)
        return real_mkdir(path, *args, **kwargs)

    def fake_imwrite(path, *args, **kwargs):
        return False if inside(path) else real_imwrite(path, *args, **kwargs)

    monkeypatch.setattr(io, "open", fake_io_open)
    monkeypatch.setattr("builtins.open", fake_io_open)
    monkeypatch.setattr(os, "open", fake_os_open)
    monkeypatch.setattr(os, "mkdir", fake_mkdir)
    monkeypatch.setattr(cv2, "imwrite", fake_imwrite)


def one_line_error(capsys, command, pattern):
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith(f"tcp {command}: error:")]
    assert len(lines) == 1, err
    assert re.fullmatch(pattern, lines[0]), lines[0]
    return lines[0]


def leftovers(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) if folder.exists() else []


@pytest.mark.parametrize(
    "err", [errno.EROFS, errno.EACCES, errno.ENOSPC, errno.EDQUOT], ids=["read-only", "forbidden", "full", "quota"]
)
def test_predict_out_into_a_folder_it_cannot_write(trained, tmp_path, monkeypatch, capsys, err):
    image = read_runlog(trained["run"]).image_path(0)
    folder = tmp_path / "out"
    folder.mkdir()
    os.chmod(folder, 0o555)
    refuse_writes(monkeypatch, folder, err)
    target = folder / "p.csv"
    assert main(["predict", "--model", str(trained["model_path"]), str(image), "--out", str(target)]) == 1
    one_line_error(capsys, "predict", re.escape(f"tcp predict: error: cannot write {target}: {os.strerror(err)}"))
    assert leftovers(folder) == []


def test_predict_overlay_onto_a_full_disk(trained, tmp_path, monkeypatch, capsys):
    image = read_runlog(trained["run"]).image_path(0)
    full = tmp_path / "full"
    full.mkdir()
    refuse_writes(monkeypatch, full, errno.ENOSPC)
    out = tmp_path / "p.csv"
    assert (
        main(
            [
                "predict",
                "--model",
                str(trained["model_path"]),
                str(image),
                "--overlay",
                str(full / "ov"),
                "--out",
                str(out),
            ]
        )
        == 1
    )
    one_line_error(
        capsys,
        "predict",
        re.escape(f"tcp predict: error: cannot write {full / 'ov'}/")
        + r"\S+\.png: "
        + re.escape(os.strerror(errno.ENOSPC)),
    )
    assert leftovers(full / "ov") == [] and not out.exists()


@pytest.mark.parametrize("fills", ["at-the-first-frame", "from-the-start"])
def test_simulate_onto_a_full_disk_names_the_cause(tmp_path, monkeypatch, capsys, fills):
    full = tmp_path / "full"
    full.mkdir()
    out = full / "sim"
    if fills == "at-the-first-frame":  # the run's folder and marker are written, then its first frame is not
        refuse_writes(monkeypatch, out / "run_000.partial" / "images", errno.ENOSPC)
        written = re.escape(f"{out}/run_000.partial/images/000000.jpg")
    else:
        refuse_writes(monkeypatch, full, errno.ENOSPC)
        written = re.escape(f"{out}/run_000.partial/") + r"\S+"
    assert main(["simulate", "--out", str(out), "--runs", "1", "--frames", "2"]) == 1
    one_line_error(
        capsys,
        "simulate",
        re.escape("tcp simulate: error: cannot write ") + written + ": " + re.escape(os.strerror(errno.ENOSPC)),
    )
    assert leftovers(out) == []  # the unfinished run is removed, not left to fill the disk
