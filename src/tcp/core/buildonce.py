"""Cache entries built once: under a lock, under a private name, renamed into place whole, verified on read.

Every cache of tcp (the simulated data sets, the per-run features, a bag's extracted frames, the trained
descriptor's features, the fitted regressors) is a set of *entries*, each a file or a folder at a path
its key names. :func:`build_once` is the one way such an entry is made and read:

1. A reader that finds the entry whole (below) reads it, taking no lock.
2. Otherwise it takes the entry's lock (:func:`tcp.core.io.file_lock`: ``flock``, or a lock file with a
   heartbeat under ``$TCP_LOCK_MODE=lockfile``; a lock left by a dead process is taken over) and looks
   again: another process may have built it meanwhile. A waiter says once on stderr which entry it waits
   for.
3. Holding the lock, a damaged entry is reported (a :class:`UserWarning` naming the entry and what is
   wrong with it), removed and rebuilt; so are the private build names of builders that died
   (:func:`tcp.core.io.private_name`) and any legacy leftovers the cache names.
4. The entry is built under a private name, its manifest written, and renamed into place: a reader sees
   it whole or not at all. When the build raises, neither the entry nor its temporary stays.

*Whole* means: the entry exists, its manifest (written with it: the size and SHA-256 of each of its
files) matches what is on disk (``check="sha256"``: sizes and digests; ``check="size"``: presence and
sizes, for folders of many images where a stat is cheap and a digest is not), and the cache's ``read``
accepts it (it raises :class:`DamagedEntry` for an entry it cannot use). With ``check=None`` no manifest is
written and ``read`` alone judges (a ``.npz`` read in full checks each member's CRC-32). A file entry's
manifest is ``<entry>.manifest.json`` beside it (written before the entry is renamed into place); a folder
entry's is :data:`DIR_MANIFEST` inside it (renamed into place with it). An entry without a manifest, left by
a tcp that wrote none, is adopted (its manifest written) when ``read`` accepts it.

This module decides how an entry is made and trusted, never what it holds: it is in no cache key.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tcp.core.cachekey import sha256_file
from tcp.core.io import file_lock, private_name, write_text_atomic

MANIFEST_FORMAT = "tcp-cache-manifest"
MANIFEST_VERSION = 1
DIR_MANIFEST = ".tcp-manifest.json"  # a folder entry's manifest, inside it
FILE_MANIFEST_SUFFIX = ".manifest.json"  # a file entry's manifest: <entry>.manifest.json beside it
CHECKS = ("sha256", "size", None)

_MISSING, _WHOLE, _UNVERIFIED, _DAMAGED = "missing", "whole", "unverified", "damaged"


class DamagedEntry(Exception):
    """Raised by a cache's ``read`` for an entry it cannot use; the message says what is wrong with it."""


@dataclass(frozen=True)
class Found:
    """An entry that was read: ``value`` is what the cache's ``read`` returned."""

    value: Any


class CacheEntry:
    """One cache entry (a file or a folder) and how it is built once and verified.

    Parameters
    ----------
    path : str or Path
        The entry. Its lock is :func:`tcp.core.io.lock_path` of it (``<entry>.lock``).
    check : {'sha256', 'size', None}
        What a reader verifies against the manifest written with the entry (see the module docstring);
        None: no manifest, ``read`` alone judges.
    what : str
        The entry's kind in messages, e.g. ``"feature cache entry"``.
    damaged, then : str
        The warning for a damaged entry reads ``f"{what} {path} is {damaged} ({reason}); {then}"``.
    leftovers : iterable of Path
        Paths that earlier versions of the cache built into (e.g. ``<entry>.building``): removed, holding
        the lock, before a build, with the private names of builders that died.
    timeout : float, optional
        Seconds to wait for another builder (:func:`tcp.core.io.file_lock`; default its own).
    """

    def __init__(
        self,
        path,
        *,
        check: str | None = "sha256",
        what: str = "cache entry",
        damaged: str = "damaged",
        then: str = "removing and rebuilding it",
        leftovers=(),
        timeout: float | None = None,
    ):
        if check not in CHECKS:
            raise ValueError(f"check={check!r} is unknown; allowed: {', '.join(map(repr, CHECKS))}")
        self.path = Path(path)
        self.check, self.what, self.damaged, self.then = check, what, damaged, then
        self.leftovers = tuple(Path(p) for p in leftovers)
        self.timeout = timeout

    # ---- the manifest ---------------------------------------------------------------------------

    @property
    def manifest_path(self) -> Path:
        """Where the entry's manifest lives (inside a folder entry, beside a file entry)."""
        if self.path.is_dir():
            return self.path / DIR_MANIFEST
        return self.path.with_name(self.path.name + FILE_MANIFEST_SUFFIX)

    def inspect(self) -> tuple[str, str]:
        """``(state, reason)``: state ``missing``, ``whole``, ``unverified`` (no manifest) or ``damaged``."""
        if not (self.path.exists() or self.path.is_symlink()):
            return _MISSING, "missing"
        if self.check is None:
            return _WHOLE, ""
        where = self.manifest_path
        if not where.is_file():
            return _UNVERIFIED, f"it has no manifest {where.name}"
        try:
            files = _manifest_files(json.loads(where.read_text()))
        except (OSError, UnicodeDecodeError, ValueError) as e:
            return _DAMAGED, f"its manifest {where.name} is unreadable: {e}"
        base = self.path if self.path.is_dir() else self.path.parent
        for rel, rec in files.items():
            problem = _file_problem(base / rel, rel, rec, self.check)
            if problem:
                return _DAMAGED, problem
        return _WHOLE, ""

    def write_manifest(self, built: Path | None = None) -> Path:
        """Write the manifest of the entry (or of its build ``built``, before it is renamed into place)."""
        built = self.path if built is None else Path(built)
        if built.is_dir():
            files = {
                str(p.relative_to(built)): _record(p)
                for p in sorted(built.rglob("*"))
                if p.is_file() and p.name != DIR_MANIFEST
            }
            where = built / DIR_MANIFEST
        else:
            files = {self.path.name: _record(built)}
            where = self.path.with_name(self.path.name + FILE_MANIFEST_SUFFIX)
        doc = {"format": MANIFEST_FORMAT, "version": MANIFEST_VERSION, "entry": self.path.name, "files": files}
        write_text_atomic(where, json.dumps(doc, indent=0, sort_keys=True) + "\n")
        return where

    # ---- reading and building ----------------------------------------------------------------------

    def read(self, read: Callable[[Path], Any]) -> Found | None:
        """The entry read by ``read(path)`` if it is whole, taking no lock; else None (missing, unverified or
        damaged: :meth:`build` looks again holding the lock, and reports what it finds)."""
        state, _ = self.inspect()
        if state != _WHOLE:
            return None
        try:
            return Found(read(self.path))
        except DamagedEntry:
            return None

    @contextmanager
    def build(self, read: Callable[[Path], Any]) -> Iterator[Build]:
        """Hold the entry's lock while the block runs; yields a :class:`Build`.

        With the lock held the entry is looked at again: whole, it is read (``build.found``); damaged, it is
        reported, removed and left to the block to rebuild into ``build.tmp`` and :meth:`Build.commit`.
        Whatever the block leaves uncommitted (it raised, or it never committed) is removed on the way out.
        """
        with file_lock(self.path, timeout=self.timeout):
            b = Build(self)
            b.found = self._look_holding_the_lock(read)
            if b.found is None:
                self._clear_leftovers()
            try:
                yield b
            finally:
                b.discard()

    def _look_holding_the_lock(self, read) -> Found | None:
        state, reason = self.inspect()
        if state == _MISSING:
            return None
        if state != _DAMAGED:
            try:
                found = Found(read(self.path))
            except DamagedEntry as e:
                reason = str(e) if state == _WHOLE else f"{reason}, and {e}"
            else:
                if state == _UNVERIFIED:  # left by a tcp that wrote no manifest, and read whole: adopt it
                    self.write_manifest()
                return found
        self.reject(reason)
        return None

    def reject(self, reason: str) -> None:
        """Report the entry as damaged (a warning naming it and ``reason``) and remove it with its manifest.
        Call it holding the lock (inside :meth:`build`, or :func:`tcp.core.io.file_lock` of the entry)."""
        warnings.warn(f"{self.what} {self.path} is {self.damaged} ({reason}); {self.then}", stacklevel=2)
        self.remove()

    def remove(self) -> None:
        """Remove the entry and its manifest (holding the lock)."""
        sidecar = self.path.with_name(self.path.name + FILE_MANIFEST_SUFFIX)
        _remove(self.path)
        sidecar.unlink(missing_ok=True)

    def _clear_leftovers(self) -> None:
        """Remove the private build names of builders of this entry that died, and the legacy leftovers.
        Holding the lock: no live builder owns one."""
        pattern = re.compile(rf"\.{re.escape(self.path.name)}\.\d+-[0-9a-f]{{8}}\.partial")
        parent = self.path.parent
        stale = [p for p in parent.iterdir() if pattern.fullmatch(p.name)] if parent.is_dir() else []
        for p in [*self.leftovers, *stale]:
            _remove(p)


class Build:
    """A build of an entry in progress, its lock held (:meth:`CacheEntry.build`).

    Attributes
    ----------
    found : Found or None
        The entry as another process completed it (then build nothing), else None.
    tmp : Path
        The private name to build into (:func:`tcp.core.io.private_name`; not created: write a file there,
        or make a folder).
    """

    def __init__(self, entry: CacheEntry):
        self.entry = entry
        self.found: Found | None = None
        self.tmp = private_name(entry.path)
        self.committed = False

    def commit(self) -> Path:
        """Write the manifest of ``tmp`` and rename it into place as the entry (the lock still held)."""
        entry, path = self.entry, self.entry.path
        if not (self.tmp.exists() or self.tmp.is_symlink()):
            raise FileNotFoundError(f"nothing was built for {entry.what} {path} (expected {self.tmp})")
        manifest = entry.write_manifest(self.tmp) if entry.check is not None else None
        try:
            if path.exists() or path.is_symlink():
                _remove(path)
            os.replace(self.tmp, path)
        except BaseException:
            if manifest is not None and not self.tmp.is_dir():
                manifest.unlink(missing_ok=True)
            raise
        self.committed = True
        return path

    def discard(self) -> None:
        """Remove ``tmp`` unless it was committed."""
        if not self.committed:
            _remove(self.tmp)


def build_once(path, build: Callable[[Path], Any], read: Callable[[Path], Any], **options) -> tuple[Any, bool]:
    """The cache entry ``path`` read, else built once (whichever process gets its lock first); ``(value, hit)``.

    Parameters
    ----------
    path : str or Path
        The entry (a file or a folder).
    build : callable
        ``build(tmp)`` writes the entry at ``tmp`` (a file, or a folder it creates) and returns the value a
        miss returns. It runs holding the entry's lock; when it raises, nothing of it stays.
    read : callable
        ``read(path)`` reads a whole entry; it raises :class:`DamagedEntry` for one it cannot use (which is
        then reported, removed and rebuilt).
    **options
        :class:`CacheEntry`'s ``check``, ``what``, ``damaged``, ``then``, ``leftovers``, ``timeout``.

    Returns
    -------
    value : object
        ``read(path)`` on a hit, ``build(tmp)``'s result on a miss.
    hit : bool
        Whether the entry was read rather than built by this call.

    Examples
    --------
    >>> def build(tmp):
    ...     tmp.write_text("hello")
    ...     return "hello"
    >>> value, hit = build_once(folder / "greeting.txt", build, read=lambda p: p.read_text())  # doctest: +SKIP
    """
    entry = CacheEntry(path, **options)
    found = entry.read(read)
    if found is not None:
        return found.value, True
    with entry.build(read) as b:
        if b.found is not None:
            return b.found.value, True
        value = build(b.tmp)
        b.commit()
        return value, False


# ---- helpers ---------------------------------------------------------------------------------------


def _manifest_files(doc) -> dict:
    """The ``files`` of a manifest document; ValueError for anything that is not one."""
    if not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT or not isinstance(doc.get("files"), dict):
        raise ValueError(f"not a {MANIFEST_FORMAT} document")
    if doc.get("version") != MANIFEST_VERSION:
        raise ValueError(f"version {doc.get('version')!r}, expected {MANIFEST_VERSION}")
    for rel, rec in doc["files"].items():
        ok = isinstance(rec, dict) and isinstance(rec.get("size"), int) and isinstance(rec.get("sha256"), str)
        if not ok or Path(rel).is_absolute() or ".." in Path(rel).parts:
            raise ValueError(f"bad record for {rel!r}")
    return doc["files"]


def _file_problem(path: Path, rel: str, rec: dict, check: str) -> str:
    """What is wrong with one file of an entry against its manifest record; '' when nothing is."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return f"{rel} is missing"
    except OSError as e:
        return f"{rel} cannot be read: {e.strerror or e}"
    if size != rec["size"]:
        return f"{rel} has {size} bytes, its manifest says {rec['size']}"
    if check == "sha256":
        try:
            digest = sha256_file(path)
        except OSError as e:
            return f"{rel} cannot be read: {e.strerror or e}"
        if digest != rec["sha256"]:
            return f"the SHA-256 of {rel} is not the one its manifest records"
    return ""


def _record(path: Path) -> dict:
    return {"size": path.stat().st_size, "sha256": sha256_file(path)}


def _remove(path: Path) -> None:
    """Remove a file, link or folder tree; nothing if it is gone."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()
