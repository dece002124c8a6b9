"""Small I/O helpers: atomic writes (nothing already written is lost), file locks, CSV tables."""

from __future__ import annotations

import csv
import fcntl
import hashlib
import os
import re
import secrets
import shutil
import sys
import tempfile
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from tcp.errors import InputError, LockTimeout

# how long a builder waits for another process's build of the same cache entry (the default data set
# takes minutes to simulate; a wait this long means that process is stuck, not busy)
LOCK_TIMEOUT_S = 6 * 3600.0
_HELD: set = set()  # (lock file, thread) of the locks this process holds: file_lock is re-entrant per thread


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


def lock_path(entry) -> Path:
    """The lock file of a cache entry: ``<entry>.lock`` beside it."""
    entry = Path(entry)
    return entry.with_name(entry.name + ".lock")


@contextmanager
def file_lock(entry, timeout: float | None = None, poll: float = 0.1):
    """Hold an exclusive lock on the cache entry ``entry`` (file or folder) while the block runs.

    The lock is ``fcntl.flock`` on ``<entry>.lock``, so it is released when the holder exits, however it
    exits; it works between processes on a local filesystem, and between threads (a thread that holds it
    may take it again). The holder removes the lock file before releasing it, and a process that locked a
    file another one has just removed tries again, so no lock file stays behind. A second process blocks,
    says once on stderr which entry it waits for, and raises :class:`tcp.errors.LockTimeout` after
    ``timeout`` seconds (default :data:`LOCK_TIMEOUT_S`). The usual use: check for the entry, else take
    the lock, check again (another process may have completed it meanwhile), else build it under a
    private name and rename it into place (:func:`private_name`, :func:`atomic_path`).
    """
    lock = lock_path(entry)
    held = (str(lock.resolve()), threading.get_ident())
    if held in _HELD:  # this thread holds it already: a second flock on a new descriptor would wait forever
        yield lock
        return
    lock.parent.mkdir(parents=True, exist_ok=True)
    timeout = LOCK_TIMEOUT_S if timeout is None else float(timeout)
    fd = _acquire(lock, entry, timeout, poll)
    _HELD.add(held)
    try:
        yield lock
    finally:
        _HELD.discard(held)
        try:
            os.unlink(lock)  # while still holding it: a waiter then finds its file gone and starts over
        finally:
            os.close(fd)  # releases the lock


def _acquire(lock: Path, entry, timeout: float, poll: float) -> int:
    """A descriptor of ``lock`` holding its flock, the file still in place (not removed by its last holder)."""
    start = time.monotonic()
    told = False
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            waited = time.monotonic() - start
            if waited >= timeout:
                raise LockTimeout(entry, waited, lock) from None
            if not told:
                print(f"tcp: waiting for {entry}: another process is building it (lock {lock})", file=sys.stderr, flush=True)
                told = True
            time.sleep(poll)
            continue
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)  # locked a file its holder removed meanwhile: take the new one


def private_name(entry) -> Path:
    """A name beside ``entry`` that no other process or call uses: ``.<name>.<pid>-<random>.partial``."""
    entry = Path(entry)
    return entry.with_name(f".{entry.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.partial")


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


_SAFE_NAME = re.compile(r"[^A-Za-z0-9._-]")


def safe_name(text, max_len: int = 64) -> str:
    """``text`` (a name read from a file or a server) as one harmless path component.

    Characters outside ``[A-Za-z0-9._-]`` become ``_``; ``''``, ``'.'`` and ``'..'`` become ``_``; a name
    longer than ``max_len`` is cut. When anything changed, ``-`` and the first 8 hex digits of the
    original's SHA-256 are appended, so distinct names stay distinct. A name that is already safe is
    returned unchanged (cache and output names of ordinary runs do not move).

    Parameters
    ----------
    text : object
        The name; ``str(text)`` is used.
    max_len : int
        Longest result before the hash suffix.

    Returns
    -------
    str
        A name without path separators that is neither empty, ``.`` nor ``..``.
    """
    original = str(text)
    name = _SAFE_NAME.sub("_", original)[:max_len]
    if name in ("", ".", ".."):
        name = "_"
    if name == original:
        return name
    return f"{name}-{hashlib.sha256(original.encode('utf-8', 'surrogatepass')).hexdigest()[:8]}"


def replace_path(new, dest) -> Path:
    """Move ``new`` to ``dest``; an existing ``dest`` is renamed aside first and removed only once ``new`` is
    in its place (moved back if that fails). Whether ``dest`` may be replaced is the caller's decision."""
    new, dest = Path(new), Path(dest)
    if not (dest.exists() or dest.is_symlink()):
        os.rename(new, dest)  # an existing non-empty folder of that name makes this fail: nothing is lost
        return dest
    aside = dest.with_name(f".{dest.name}.replaced-{os.getpid()}-{secrets.token_hex(4)}")
    os.rename(dest, aside)
    try:
        os.rename(new, dest)
    except BaseException:
        os.rename(aside, dest)
        raise
    if aside.is_dir() and not aside.is_symlink():
        shutil.rmtree(aside)
    else:
        aside.unlink()
    return dest
