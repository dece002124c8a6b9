"""A bag's frames extracted once: the compressed bytes of each image message, without decoding (raw images are
stored as PNG, pixel for pixel), written to ``<cache>/bags/<hash>/images/`` as the bag is read, so that the
RunLog's per-frame path (``image_path``, ``load_image``) is the folder format's. The key (:func:`_cache_key`)
holds the bag's path and content, the image topic, the side file and the bag reader's code.
"""

from __future__ import annotations

import hashlib
import shutil
from contextlib import ExitStack
from pathlib import Path

import cv2
import numpy as np

from tcp.core.cachekey import BAG_FRAME_LIBRARIES, BAG_FRAME_MODULES, cache_root, code_key, files_hash
from tcp.core.buildonce import Build, CacheEntry, DamagedEntry
from tcp.core.errors import InputError
from tcp.data.rosbag.topics import RAW_ENCODINGS

CACHE_VERSION = 2


def _bag_files(path: Path):
    return sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else [path]


def _cache_key(path: Path, side_path: Path, image_topic: str) -> str:
    """Key of a bag's extracted frames: the bag's path and full content (:func:`tcp.core.cachekey.files_hash`),
    the image topic, the side file, and the bag reader's code."""
    import json

    h = hashlib.sha256(f"{CACHE_VERSION}|{path.resolve()}|{image_topic}".encode())
    h.update(json.dumps(code_key(BAG_FRAME_MODULES, BAG_FRAME_LIBRARIES), sort_keys=True).encode())
    h.update(f"|{files_hash(_bag_files(path))}".encode())
    if side_path.is_file():
        h.update(side_path.read_bytes())
    return h.hexdigest()[:16]


def _image_bytes(msg, msgtype, where):
    """(bytes, ext) of one image message: compressed bytes as they are, a raw Image encoded as PNG (lossless)."""
    if msgtype.endswith("CompressedImage"):
        data = bytes(np.asarray(msg.data, dtype=np.uint8))
        if data[:2] == b"\xff\xd8":
            return data, "jpg"
        if data[:4] == b"\x89PNG":
            return data, "png"
        raise InputError(where, f"CompressedImage format {msg.format!r}: data is neither JPEG nor PNG")
    enc = msg.encoding.lower()
    ch = RAW_ENCODINGS.get(enc)
    if ch is None:
        raise InputError(
            where, f"Image encoding {msg.encoding!r} not supported (expected one of {', '.join(RAW_ENCODINGS)})"
        )
    raw = np.asarray(msg.data, dtype=np.uint8)
    if msg.step < msg.width * ch or raw.size != msg.height * msg.step:
        raise InputError(
            where,
            f"Image data size {raw.size} does not match height {msg.height} x step {msg.step} "
            f"(width {msg.width} x {ch} bytes at least)",
        )
    img = raw.reshape(msg.height, msg.step)[:, : msg.width * ch].reshape(msg.height, msg.width, ch)
    if enc == "rgb8":
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise InputError(where, "cannot encode the raw image as PNG")
    return buf.tobytes(), "png"


class _FrameSink:
    """Writes each image message's bytes (:func:`_image_bytes`) under ``root`` as the bag is read, into a
    folder private to this process renamed to ``root`` by :meth:`commit` (an interrupted read leaves no half
    cache); a complete earlier extraction (``frames.txt`` and its files, checked against the manifest written
    with them) is reused without writing anything. The entry is built once (:class:`tcp.core.buildonce.CacheEntry`):
    while it extracts, the sink holds ``root``'s file lock, so another process reading the same bag waits, then
    reuses the frames this one wrote; a damaged extraction is reported, removed and extracted again."""

    def __init__(self, root: Path, where: str, base_ns: int, offset: float):
        self.root, self.where, self.base_ns, self.offset = root, where, int(base_ns), float(offset)
        self.tmp: Path | None = None
        self._lock: ExitStack | None = None
        self._build: Build | None = None
        # with the lock held, build folders (``<root>.partial`` of earlier versions) are left by reads that died
        self.entry = CacheEntry(
            root, check="size", what="bag frame cache", leftovers=[root.with_name(root.name + ".partial")]
        )
        found = self.entry.read(self._read)
        if found is None:
            self._lock = ExitStack()
            self._build = self._lock.enter_context(self.entry.build(self._read))
            found = self._build.found  # extracted by another process while this one waited
            if found is not None:
                self.release()
        self.cached = None if found is None else found.value
        self.files: list[str] = []

    def _read(self, root: Path) -> list:
        files = self._complete()
        if files is None:
            raise DamagedEntry("frames.txt or a frame file it lists is missing")
        return files

    def _complete(self) -> list | None:
        index = self.root / "frames.txt"
        if index.is_file():
            files = index.read_text().split()
            if all((self.root / f).is_file() for f in files):
                return files
        return None

    def add(self, i: int, ns: int, msg, msgtype: str) -> None:
        if self.cached is not None:
            return
        tmp = self._folder()
        t = (ns - self.base_ns) / 1e9 + self.offset
        b, ext = _image_bytes(msg, msgtype, f"{self.where} (message {i} at t={t:.9f} s)")
        rel = f"images/{i:06d}.{ext}"
        (tmp / rel).write_bytes(b)
        self.files.append(rel)

    def _building(self) -> Build:
        """The entry's build in progress: there is one whenever no earlier extraction is reused."""
        assert self._build is not None, "no build: the frames of an earlier extraction are reused"
        return self._build

    def _folder(self) -> Path:
        """The private folder the frames are written to, made at the first frame (or at the commit of none)."""
        if self.tmp is None:
            self.tmp = self._building().tmp
            (self.tmp / "images").mkdir(parents=True)
        return self.tmp

    def commit(self, frame_id) -> list | None:
        """The frames' paths relative to ``root``, named by ``frame_id``; ``None`` when the reused cache
        does not hold one file per image message (then read the bag again without it)."""
        try:
            if self.cached is not None:
                return self.cached if len(self.cached) == len(frame_id) else None
            tmp = self._folder()
            files = []
            for i, rel in enumerate(self.files):
                named = f"images/{int(frame_id[i]):06d}{Path(rel).suffix}"
                files.append(named)
            if files != self.files:  # side-file frame ids: rename in two steps (new names may collide with old)
                for rel in self.files:
                    (tmp / rel).rename(tmp / (rel + ".tmp"))
                for rel, named in zip(self.files, files):
                    (tmp / (rel + ".tmp")).rename(tmp / named)
            (tmp / "frames.txt").write_text("\n".join(files) + "\n")
            self._building().commit()  # its manifest written, renamed to root
            self.tmp = None
            return files
        finally:
            self.release()

    def release(self) -> None:
        """Remove an uncommitted extraction and release the lock (also when reading the bag failed)."""
        if self.tmp is not None and self.tmp.is_dir():
            shutil.rmtree(self.tmp, ignore_errors=True)
        self.tmp = None
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def __del__(self):
        self.release()


def _cache_dir(cfg) -> Path:
    if cfg.cache_dir is not None:
        return Path(cfg.cache_dir)

    return cache_root()
