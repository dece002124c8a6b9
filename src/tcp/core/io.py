"""Small I/O helpers: atomic writes (nothing already written is lost), file locks, CSV tables."""

from __future__ import annotations

import contextlib
import csv
import errno
import fcntl
import hashlib
import json
import os
import re
import secrets
import shutil
import socket
import sys
import tempfile
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from tcp.core.errors import InputError, LockTimeout, write_error

# how long a builder waits for another process's build of the same cache entry (the default data set
# takes minutes to simulate; a wait this long means that process is stuck, not busy)
LOCK_TIMEOUT_S = 6 * 3600.0
_HELD: set = set()  # (lock file, thread) of the locks this process holds: file_lock is re-entrant per thread


@contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one rename.

    An ``OSError`` on the way (a full disk, a read-only folder) is raised as a :class:`~tcp.core.errors.WriteError`
    naming ``path`` and the cause; the temporary file is removed."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
        os.close(fd)
    except OSError as e:
        raise write_error(path, e) from e
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; the result gets the usual permissions
        os.replace(tmp, path)
    except BaseException as e:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(e, OSError):
            raise write_error(path, e) from e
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
    says once on stderr which entry it waits for, and raises :class:`tcp.core.errors.LockTimeout` after
    ``timeout`` seconds (default :data:`LOCK_TIMEOUT_S`). The usual use: check for the entry, else take
    the lock, check again (another process may have completed it meanwhile), else build it under a
    private name and rename it into place (:func:`private_name`, :func:`atomic_path`); a cache does all of
    that, and verifies its entries on read, through :func:`tcp.core.buildonce.build_once`.

    Where the filesystem refuses ``flock`` (Lustre mounted ``noflock``, some NFS set-ups) the lock falls
    back to a lock file created with ``O_EXCL`` that names its owner (host, PID, SLURM job) and whose
    modification time the holder refreshes every :data:`HEARTBEAT_S` seconds: a waiter takes it over when
    its owner is a dead process of this host, or when its heartbeat is older than ``$TCP_LOCK_STALE_S``
    (default :data:`STALE_S`). ``$TCP_LOCK_MODE`` = ``auto`` (default: flock, else the lock file),
    ``flock`` or ``lockfile`` chooses.
    """
    lock = lock_path(entry)
    held = (str(lock.resolve()), threading.get_ident())
    if held in _HELD:  # this thread holds it already: a second flock on a new descriptor would wait forever
        yield lock
        return
    lock.parent.mkdir(parents=True, exist_ok=True)
    timeout = LOCK_TIMEOUT_S if timeout is None else float(timeout)
    mode = lock_mode()
    fd = None
    if mode != "lockfile":
        try:
            fd = _acquire(lock, entry, timeout, poll)
        except OSError as e:
            if mode == "flock" or isinstance(e, BlockingIOError) or e.errno not in _NO_FLOCK:
                raise
            print(
                f"tcp: {lock.parent} refuses flock ({os.strerror(e.errno)}): using lock files with a heartbeat",
                file=sys.stderr,
                flush=True,
            )
    beat = _acquire_lockfile(lock, entry, timeout, poll) if fd is None else None
    _HELD.add(held)
    try:
        yield lock
    finally:
        _HELD.discard(held)
        if beat is not None:
            beat.release()
        else:
            try:
                os.unlink(lock)  # while still holding it: a waiter then finds its file gone and starts over
            finally:
                assert fd is not None  # no heartbeat: the lock is this flock descriptor
                os.close(fd)  # releases the lock


def _acquire(lock: Path, entry, timeout: float, poll: float) -> int:
    """A descriptor of ``lock`` holding its flock, the file still in place (not removed by its last holder)."""
    start = time.monotonic()
    told = False
    while True:
        existed = os.path.exists(lock)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            waited = time.monotonic() - start
            if waited >= timeout:
                raise LockTimeout(entry, waited, lock) from None
            if not told:
                print(
                    f"tcp: waiting for {entry}: another process is building it (lock {lock})",
                    file=sys.stderr,
                    flush=True,
                )
                told = True
            time.sleep(poll)
            continue
        except OSError:  # flock refused: the empty file this probe made would hold up the lock-file fallback
            os.close(fd)
            if not existed:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(lock)
            raise
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)  # locked a file its holder removed meanwhile: take the new one


LOCK_MODES = ("auto", "flock", "lockfile")
HEARTBEAT_S = 5.0  # how often a lock file's holder refreshes its modification time
STALE_S = 60.0  # a lock file whose heartbeat is older than this is taken over ($TCP_LOCK_STALE_S)
_NO_FLOCK = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL}


def lock_mode() -> str:
    """``$TCP_LOCK_MODE`` (auto | flock | lockfile); a ValueError naming the variable for anything else."""
    mode = os.environ.get("TCP_LOCK_MODE", "auto") or "auto"
    if mode not in LOCK_MODES:
        raise ValueError(f"TCP_LOCK_MODE={mode!r} is unknown; allowed: {', '.join(LOCK_MODES)}")
    return mode


def _stale_after() -> float:
    v = os.environ.get("TCP_LOCK_STALE_S")
    try:
        return STALE_S if v in (None, "") else float(v)
    except ValueError:
        raise ValueError(f"TCP_LOCK_STALE_S={v!r} is not a number of seconds") from None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def lock_owner(lock) -> dict | None:
    """What a lock file says of its holder (host, pid, slurm_job, token); None if unreadable or gone."""
    try:
        owner = json.loads(Path(lock).read_text())
    except (OSError, ValueError):
        return None
    return owner if isinstance(owner, dict) else None


def _is_stale(lock: Path, stale_s: float) -> bool:
    """A lock file whose owner is a dead process of this host, or whose heartbeat is older than ``stale_s``."""
    try:
        age = time.time() - os.stat(lock).st_mtime
    except FileNotFoundError:
        return False
    owner = lock_owner(lock)
    if owner and owner.get("host") == socket.gethostname() and isinstance(owner.get("pid"), int):
        if not _pid_alive(owner["pid"]):
            return True
    return age > stale_s


def _take_over(lock: Path, stale_s: float) -> None:
    """Move a stale lock file aside (one waiter wins the rename); put it back if it turned out alive."""
    aside = lock.with_name(f"{lock.name}.stale-{uuid.uuid4().hex[:8]}")
    try:
        os.rename(lock, aside)
    except FileNotFoundError:
        return
    if not _is_stale(aside, stale_s):  # its holder beat, or a new holder took it, between the check and the rename
        try:
            os.link(aside, lock)  # only if no new lock exists meanwhile
        except FileExistsError:
            pass
    os.unlink(aside)


class _Heartbeat:
    """A held lock file: a daemon thread refreshes its modification time while its token is in it."""

    def __init__(self, lock: Path, token: str):
        self.lock, self.token = lock, token
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"tcp-lock-{lock.name}", daemon=True)
        self._thread.start()

    def ours(self) -> bool:
        owner = lock_owner(self.lock)
        if not owner:
            return False
        return owner.get("token") == self.token

    def _run(self):
        while not self._stop.wait(HEARTBEAT_S):
            if not self.ours():
                return
            try:
                os.utime(self.lock)
            except OSError:
                return

    def release(self):
        self._stop.set()
        self._thread.join(timeout=HEARTBEAT_S + 1)
        if self.ours():
            os.unlink(self.lock)


def _acquire_lockfile(lock: Path, entry, timeout: float, poll: float) -> _Heartbeat:
    """Create ``lock`` with O_EXCL, naming this process, and start its heartbeat; wait, take over or time out."""
    start = time.monotonic()
    stale_s = _stale_after()
    told = False
    token = uuid.uuid4().hex
    owner = {
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "slurm_job": os.environ.get("SLURM_JOB_ID", ""),
        "token": token,
    }
    while True:
        try:
            fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            if _is_stale(lock, stale_s):
                _take_over(lock, stale_s)
                continue
            waited = time.monotonic() - start
            if waited >= timeout:
                raise LockTimeout(entry, waited, lock) from None
            if not told:
                held_by = lock_owner(lock) or {}
                print(
                    f"tcp: waiting for {entry}: another process is building it (lock file {lock}, held by "
                    f"{held_by.get('host', '?')} pid {held_by.get('pid', '?')})",
                    file=sys.stderr,
                    flush=True,
                )
                told = True
            time.sleep(poll)
            continue
        with os.fdopen(fd, "w") as f:
            json.dump(owner, f)
        return _Heartbeat(lock, token)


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
        raw: dict[str, list[str]] = {k: [] for k in want}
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
                    raise InputError(
                        path, f"row {j + 2}, column '{k}': cannot parse {s!r} as {dtype.__name__}"
                    ) from None
                if dtype is int and not -(2**63) <= int(s) < 2**63:
                    raise InputError(
                        path, f"row {j + 2}, column '{k}': {s!r} is outside the 64-bit integer range"
                    ) from None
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
