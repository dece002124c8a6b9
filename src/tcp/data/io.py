"""Small I/O helpers: atomic writes (nothing already written is lost), CSV tables."""

from __future__ import annotations

import csv
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from tcp.errors import InputError


@contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; the result gets the usual permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text_atomic(path, text: str):
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_csv(path, columns: dict, float_format="%.9g"):
    """Write equal-length columns as a CSV with a header, atomically."""
    names = list(columns)
    n = {len(v) for v in columns.values()}
    if len(n) > 1:
        raise ValueError(f"columns of {path} have different lengths: {dict((k, len(v)) for k, v in columns.items())}")
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        cols = []
        for k in names:
            v = columns[k]
            if isinstance(v, np.ndarray) and v.dtype.kind == "f":
                cols.append([float_format % x for x in v])
            else:
                cols.append([str(x) for x in v])
        w.writerows(zip(*cols))


def read_csv(path, required: dict, optional: dict | None = None) -> dict:
    """Read a CSV with a header into numpy columns.

    Parameters
    ----------
    required, optional : dict
        Column name -> numpy dtype (``float``, ``int`` or ``str``). A missing required column, or a
        value that does not parse, raises :class:`InputError` naming the file, row and column.
    """
    path = Path(path)
    optional = optional or {}
    if not path.is_file():
        raise InputError(path, "file not found")
    with open(path, newline="") as f:
        reader = csv.reader(f)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise InputError(path, f"empty file; expected a header with columns {list(required)}") from None
        missing = [c for c in required if c not in header]
        if missing:
            raise InputError(path, f"missing column(s) {missing}; found {header}, expected {list(required)}")
        want = {**required, **{k: v for k, v in optional.items() if k in header}}
        idx = {k: header.index(k) for k in want}
        raw = {k: [] for k in want}
        for row_no, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) < len(header):
                raise InputError(path, f"row {row_no} has {len(row)} fields, header has {len(header)}")
            for k, i in idx.items():
                raw[k].append(row[i].strip())
    out = {}
    for k, dtype in want.items():
        if dtype is str:
            out[k] = np.array(raw[k], dtype=object)
            continue
        try:
            out[k] = np.array(raw[k], dtype=np.float64 if dtype is float else np.int64)
        except (ValueError, OverflowError):
            for j, s in enumerate(raw[k]):
                try:
                    float(s) if dtype is float else int(s)
                except ValueError:
                    raise InputError(path, f"row {j + 2}, column '{k}': cannot parse {s!r} as {dtype.__name__}") from None
                if dtype is int and not -2**63 <= int(s) < 2**63:
                    raise InputError(path, f"row {j + 2}, column '{k}': {s!r} is outside the 64-bit integer range") from None
            raise
    return out
