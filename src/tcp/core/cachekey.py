"""What cache keys are made of: the code a cache depends on, and the full content of the files it reads.

Two things make a cached result stale: its inputs changed, or the code that computed it did. So every
cache key holds

* :func:`source_hash` of the modules that cache depends on (``SIM_MODULES``, :func:`feature_modules`,
  :func:`fit_modules`, ``BAG_FRAME_MODULES``, :func:`figure_modules`), never of the whole package:
  editing the README or the comparison tool leaves every cache valid, editing the figures only the
  figure cache. A module is hashed as its syntax tree without
  docstrings (``ast.dump``), so comments, docstrings and formatting do not count; a name
  ``"pkg.mod:Name"`` hashes only that top-level definition. :func:`library_versions` adds the versions
  of the libraries that compute the result: each set's own list (numpy, OpenCV, ...) and every
  third-party library its modules import (:func:`imported_libraries`, read from their syntax trees: a
  plugin stage importing torch or scikit-image brings that version; progress bars do not count).
* :func:`file_digest` (:func:`file_digests`) of its inputs: the SHA-256 of each file's full content,
  remembered by the file's (size, mtime_ns, inode, ctime_ns) in this process and in a small index under
  the cache root (``<cache>/digests/``, one JSON file per folder, written atomically), so each file is
  read and hashed once. A file rewritten in place changes its mtime and its ctime; restoring the mtime
  with ``os.utime`` still changes the ctime (which no user call can set back), so it is hashed again.
  What is *not* seen: a change that keeps all four (a filesystem that does not keep them, or a
  raw-device edit).

This module imports only the standard library (and :mod:`tcp.core.errors`, the cache root lazily).
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import json
import os
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path

from tcp.core.errors import InputError

INDEX_FOLDER = "digests"
INDEX_VERSION = 1
CODE_INDEX_TAG = "code-of:"  # the indexes of source files are apart from those of data files in the same folder
_CHUNK = 1 << 20

SIM_MODULES = (
    "tcp.sim.__init__",
    "tcp.sim.config",
    "tcp.sim.looks",
    "tcp.sim.photos",
    "tcp.sim.dynamics",
    "tcp.sim.render",
    "tcp.sim.simulate",
    "tcp.sim.terrain",
    "tcp.sim.noise",
    "tcp.sim.shading",
    "tcp.robot.camera",
    "tcp.robot.geometry",
    "tcp.data.runlog",
    "tcp.data.images",
    "tcp.core.io",
)
"""What simulated run logs depend on: the simulator (not :mod:`tcp.sim.stats`, which only reads, nor
:mod:`tcp.sim.source`, which only caches), the camera, the robot geometry and the run-log writer."""
SIM_LIBRARIES = ("numpy", "cv2", "skimage", "yaml")

BAG_READER_MODULES = (
    "tcp.data.rosbag.reader",
    "tcp.data.rosbag.decode",
    "tcp.data.rosbag.frames",
    "tcp.data.rosbag.sidefile",
    "tcp.data.rosbag.config",
    "tcp.data.rosbag.topics",
)
"""The bag reader (:func:`tcp.data.rosbag.reader.read_rosbag`) and the modules of :mod:`tcp.data.rosbag` it imports
(not the writer)."""

FEATURE_MODULES = (
    "tcp.stages.__init__",
    "tcp.stages.roi",
    "tcp.stages.tnud",
    "tcp.stages.contrast",
    "tcp.stages.descriptor",
    "tcp.stages.sfta",
    "tcp.stages.otsu",
    "tcp.stages.motion",
    "tcp.data.perframe",
    "tcp.data.featurecache",
    "tcp.data.dataset",
    "tcp.data.samples",
    "tcp.data.trained",
    "tcp.data.pairing",
    "tcp.data.runlog",
    "tcp.data.images",
    *BAG_READER_MODULES,
    "tcp.data.truth",
    "tcp.core.io",
    "tcp.core.numcsv",
    "tcp.robot.camera",
    "tcp.robot.color",
    "tcp.robot.geometry",
    "tcp.core.plugins",
    "tcp.core.contracts",
    "tcp.core.protocols",
)
"""What the per-run features depend on besides the configured stages' own modules: the built-in stages,
the per-frame loop (:mod:`tcp.data.perframe`) and the entries' format (:mod:`tcp.data.featurecache`), pairing
(with the ROI combine rule of :mod:`tcp.core.contracts`), and reading run logs and bags. The key of a trainable
descriptor's features (:func:`tcp.data.trained.trained_cache_key`) holds the same code, so the samples
they are computed from (:mod:`tcp.data.dataset`, :mod:`tcp.data.samples`) and the fit itself
(:mod:`tcp.data.trained`) are listed too."""
FEATURE_LIBRARIES = ("numpy", "cv2", "scipy")

FIT_MODULES = (
    "tcp.stages.__init__",
    "tcp.stages.regressor",
    "tcp.gp.__init__",
    "tcp.gp.linalg",
    "tcp.gp.kernels",
    "tcp.gp.predictive",
    "tcp.gp.fitted",
    "tcp.gp.lml",
    "tcp.gp.optimise",
    "tcp.gp.speed_lml",
    "tcp.gp.exact",
    "tcp.gp.svgp",
    "tcp.core.plugins",
    "tcp.core.protocols",
    "tcp.model.gated:_encode",
    "tcp.model.gated:_decode",
    "tcp.model.gated:_ARRAY_TAG",
    "tcp.model.gated:_META_KEY",
)
"""What a cached fit depends on: the stage registration, the GP package (every module of :mod:`tcp.gp`), the
registry that resolves a saved state's classes, and the encoding of their state in a fit-cache file."""
FIT_LIBRARIES = ("numpy", "scipy", "torch", "gpytorch", "linear_operator")

BAG_FRAME_MODULES = (
    *BAG_READER_MODULES,
    "tcp.data.runlog",
    "tcp.data.images",
    "tcp.data.pairing",
    "tcp.core.io",
    "tcp.robot.camera",
    "tcp.robot.geometry",
    "tcp.core.contracts",
)
"""What a bag's extracted frames depend on: the bag reader and the modules it imports."""
BAG_FRAME_LIBRARIES = ("numpy", "cv2", "rosbags")

FIGURE_MODULES = (
    "tcp.reporting.figures",
    "tcp.stages.__init__",
    "tcp.stages.roi",
    "tcp.data.pairing",
    "tcp.data.runlog",
    "tcp.data.images",
    "tcp.core.io",
    "tcp.core.numcsv",
    "tcp.data.truth",
    "tcp.robot.camera",
    "tcp.robot.geometry",
    "tcp.core.plugins",
    "tcp.core.contracts",
    "tcp.core.protocols",
)
"""What the data figures (contact sheet, acceleration trace) depend on besides a plugin ROI stage's package:
the drawing, the default ROI, pairing, reading run logs and their ground truth."""
FIGURE_LIBRARIES = ("numpy", "cv2", "matplotlib")

NOT_RESULT_LIBRARIES = frozenset({"tqdm"})
"""Libraries imported only to show progress: their version never changes a result, so never part of a key."""


# ---- code -----------------------------------------------------------------------------------------


def cache_root() -> Path:
    """``$TCP_CACHE_DIR`` if set, else the user's cache directory (``~/.cache/tcp`` on Linux)."""
    env = os.environ.get("TCP_CACHE_DIR")
    if env:
        return Path(env).expanduser().resolve()
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("tcp"))


def stage_module(obj) -> str:
    """The module set entry for a built stage (or any object): its own module inside tcp, else the
    top-level package of the plugin that defines it (a plugin's stage may use any of its modules)."""
    module = type(obj).__module__ if not isinstance(obj, type) else obj.__module__
    return module if module == "tcp" or module.startswith("tcp.") else module.split(".")[0]


def target_module(target: str) -> str:
    """The module set entry for a config's ``_target_`` (``pkg.module.Name``), as :func:`stage_module`."""
    module = str(target).rsplit(".", 1)[0]
    return module if module.startswith("tcp.") else module.split(".")[0]


def feature_modules(stages: dict) -> tuple:
    """:data:`FEATURE_MODULES` and the modules of the built ``roi``, ``tnud``, ``descriptor`` and ``motion``
    stages (:func:`stage_module`)."""
    own = {stage_module(stages[k]) for k in ("roi", "tnud", "descriptor", "motion") if k in stages}
    return tuple(sorted(set(FEATURE_MODULES) | own))


def fit_modules(regressor_cfg: dict) -> tuple:
    """:data:`FIT_MODULES` and the modules of the regressor's and its kernel's ``_target_`` (a plugin's)."""
    out = set(FIT_MODULES)
    for node in (regressor_cfg, (regressor_cfg or {}).get("kernel")):
        if isinstance(node, dict) and node.get("_target_"):
            out.add(target_module(node["_target_"]))
    return tuple(sorted(out))


def figure_modules(roi_stage=None) -> tuple:
    """:data:`FIGURE_MODULES` and the module of the built ROI stage the figures draw (:func:`stage_module`)."""
    own = {stage_module(roi_stage)} if roi_stage is not None else set()
    return tuple(sorted(set(FIGURE_MODULES) | own))


def module_files(name: str) -> list[Path]:
    """The source files of a module or package named ``a.b.c`` (a package: every ``.py`` under it),
    found from the top-level package's location without importing any sub-module.

    Raises
    ------
    ValueError
        The module is not installed / has no source file.
    """
    top, *rest = name.split(".")
    spec = importlib.util.find_spec(top)
    if spec is None:
        raise ValueError(f"cache key: module {name!r} is not installed")
    if not spec.submodule_search_locations:
        if rest or not spec.origin or not spec.origin.endswith(".py"):
            raise ValueError(f"cache key: module {name!r} has no Python source file")
        return [Path(spec.origin)]
    for base in spec.submodule_search_locations:
        p = Path(base).joinpath(*rest)
        if p.is_dir():
            return sorted(f for f in p.rglob("*.py") if "__pycache__" not in f.parts)
        if p.with_name(p.name + ".py").is_file():
            return [p.with_name(p.name + ".py")]
    raise ValueError(f"cache key: module {name!r} has no source file under {list(spec.submodule_search_locations)}")


def _strip_docstrings(tree: ast.Module) -> ast.Module:
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            value = first.value if isinstance(first, ast.Expr) else None
            if isinstance(value, ast.Constant) and isinstance(value.value, str):
                node.body = node.body[1:] or [ast.Pass()]
    return tree


def _defines(node: ast.stmt, name: str) -> bool:
    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
        return node.name == name
    if isinstance(node, ast.Assign):
        return any(isinstance(t, ast.Name) and t.id == name for t in node.targets)
    if isinstance(node, ast.AnnAssign):
        return isinstance(node.target, ast.Name) and node.target.id == name
    return False


_CODE_DIGESTS: dict = {}  # (path, definition name or None) -> (stat stamp, digest), this process


def _file_code_digest(path: Path, name: str | None = None) -> str:
    """:func:`_code_digest`, remembered while the file's (size, mtime_ns, inode, ctime_ns) stay: in this
    process, and on disk beside the file digests (:func:`_code_memo`), so that a new ``tcp`` process does
    not parse every module of a cache key again."""
    stamp = tuple(_stamp(path.stat()))
    hit = _CODE_DIGESTS.get((str(path), name))
    if hit is not None and hit[0] == stamp:
        return hit[1]
    digest = _code_memo(path, f"code:{name or ''}", stamp, lambda: _code_digest(path, name), _is_digest)
    _CODE_DIGESTS[(str(path), name)] = (stamp, digest)
    return digest


def _code_memo(path: Path, what: str, stamp: tuple, compute, valid):
    """``compute()`` for a source file, read from the on-disk index of its folder when an entry ``<file
    name>|<what>`` there has the file's stamp, else computed and written there (an index that cannot be
    read or written only costs computing again)."""
    folder = Path(f"{CODE_INDEX_TAG}{path.parent}")
    ipath = _index_path(cache_root(), folder)
    key = f"{path.name}|{what}"
    e = _read_index(ipath, folder, _is_code_value).get(key)
    if e is not None and tuple(e[:4]) == stamp and valid(e[4]):
        return e[4]
    value = compute()
    _write_index(ipath, folder, {key: [*stamp, value]}, _is_code_value)
    return value


def _code_digest(path: Path, name: str | None = None) -> str:
    data = path.read_bytes()
    try:
        tree = _strip_docstrings(ast.parse(data, filename=str(path)))
    except (SyntaxError, ValueError):
        tree = None
    if tree is None:  # not parseable: its bytes
        if name is not None:
            raise ValueError(f"cache key: {path} does not parse, cannot find {name!r} in it")
        return hashlib.sha256(data).hexdigest()
    if name is None:
        return hashlib.sha256(ast.dump(tree).encode()).hexdigest()
    nodes = [n for n in tree.body if _defines(n, name)]
    if not nodes:
        raise ValueError(f"cache key: {path} defines no top-level {name!r}")
    return hashlib.sha256("\n".join(ast.dump(n) for n in nodes).encode()).hexdigest()


def source_hash(modules) -> str:
    """SHA-256 (hex, 16 characters) of the code of ``modules``: each a module (``tcp.data.pairing``), a
    package (``tcp.sim``: all of its files), a package's own ``__init__`` (``tcp.sim.__init__``) or one
    top-level definition (``tcp.model.gated:_encode``). Comments, docstrings and formatting do not count.

    Raises
    ------
    ValueError
        A module is not installed, or a named definition is not in it.
    """
    h = hashlib.sha256()
    for entry in sorted(set(modules)):
        module, _, name = entry.partition(":")
        h.update(f"{entry}\n".encode())
        files = module_files(module)
        base = files[0].parent if len(files) > 1 else None
        for f in files:
            rel = f.relative_to(base).as_posix() if base is not None else f.name
            h.update(f"{rel}:{_file_code_digest(f, name or None)}\n".encode())
    return h.hexdigest()[:16]


_IMPORTS: dict = {}  # path -> (stat stamp, top-level import names), this process


def _file_imports(path: Path) -> frozenset:
    """The top-level names of the absolute imports anywhere in a source file (``import a.b`` and
    ``from a.b import c`` -> ``a``), remembered while the file's stamp stays; none if it does not parse."""
    stamp = tuple(_stamp(path.stat()))
    hit = _IMPORTS.get(str(path))
    if hit is not None and hit[0] == stamp:
        return hit[1]
    out = frozenset(_code_memo(path, "imports", stamp, lambda: _import_names(path), _is_name_list))
    _IMPORTS[str(path)] = (stamp, out)
    return out


def _import_names(path: Path) -> list:
    try:
        tree = ast.parse(path.read_bytes(), filename=str(path))
    except (SyntaxError, ValueError):
        tree = ast.Module(body=[], type_ignores=[])
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return sorted(names)


def imported_libraries(modules) -> tuple:
    """The third-party libraries the source of ``modules`` (as :func:`source_hash` takes them) imports,
    at module level or inside a function: top-level import names less the standard library, ``tcp``,
    :data:`NOT_RESULT_LIBRARIES` and the modules' own top-level packages (their code is in :func:`source_hash` already). A plugin stage
    that imports ``torch`` thus brings torch's version into its cache keys, the built-in stages do not.

    Raises
    ------
    ValueError
        A module is not installed.
    """

    entries = {str(m).partition(":")[0] for m in modules}
    own = {m.split(".")[0] for m in entries} | {"tcp"}
    names: set[str] = set()
    for m in entries:
        for f in module_files(m):
            names |= _file_imports(f)
    return tuple(
        sorted(n for n in names if n not in own and n not in sys.stdlib_module_names and n not in NOT_RESULT_LIBRARIES)
    )


_DISTRIBUTIONS: Mapping[str, list[str]] | None = None
_METADATA_SUFFIXES = (".dist-info", ".egg-info")


def installed_fingerprint() -> str:
    """SHA-256 over the metadata folders that ``importlib.metadata`` finds on ``sys.path``: each path entry,
    the names of its ``*.dist-info`` / ``*.egg-info`` entries and their ``mtime_ns``. Installing, removing or
    upgrading a distribution changes it (a new name, or a folder whose files were rewritten)."""
    h = hashlib.sha256()
    for entry in sys.path:
        h.update(f"\0{entry}\0".encode())
        try:
            with os.scandir(entry or ".") as it:
                found = sorted((e.name, e.stat().st_mtime_ns) for e in it if e.name.endswith(_METADATA_SUFFIXES))
        except OSError:
            continue
        for name, mtime in found:
            h.update(f"{name}:{mtime}\n".encode())
    return h.hexdigest()


def _is_distribution_map(value) -> bool:
    return isinstance(value, dict) and all(isinstance(k, str) and _is_name_list(v) for k, v in value.items())


def installed_distributions() -> Mapping[str, list[str]]:
    """``importlib.metadata.packages_distributions()`` (top-level import name -> distribution names),
    remembered in this process and on disk under the cache root by :func:`installed_fingerprint`: computing
    it reads the file list of every installed distribution (about 1.5 s on the 2-core AMD EPYC VM), which each
    new ``tcp`` process would pay again for the same answer. A memo that cannot be read or written only costs
    computing it again."""
    import importlib.metadata as md

    global _DISTRIBUTIONS
    if _DISTRIBUTIONS is not None:
        return _DISTRIBUTIONS
    fingerprint = installed_fingerprint()
    memo = cache_root() / INDEX_FOLDER / f"distributions-{fingerprint[:24]}.json"
    try:
        doc = json.loads(memo.read_text())
        if doc.get("version") == INDEX_VERSION and doc.get("fingerprint") == fingerprint:
            if _is_distribution_map(doc.get("distributions")):
                _DISTRIBUTIONS = doc["distributions"]
                return _DISTRIBUTIONS
    except (OSError, ValueError, AttributeError):
        pass
    found = {k: list(v) for k, v in md.packages_distributions().items()}
    _DISTRIBUTIONS = found
    try:
        _write_json(memo, {"version": INDEX_VERSION, "fingerprint": fingerprint, "distributions": found})
    except OSError:
        pass
    return found


def library_versions(import_names) -> dict:
    """``{import name: "dist==version, ..."}`` of the installed distributions providing each top-level
    import name (``cv2`` -> ``opencv-python-headless==...``); ``"absent"`` where none is installed. The map
    from import names to distributions is :func:`installed_distributions`."""
    import importlib.metadata as md

    distributions = installed_distributions()
    out = {}
    for name in sorted(set(import_names)):
        dists = sorted(set(distributions.get(name, ())))
        versions = []
        for d in dists:
            try:
                versions.append(f"{d}=={md.version(d)}")
            except md.PackageNotFoundError:
                continue
        out[name] = ", ".join(versions) or "absent"
    return out


def code_key(modules, libraries=()) -> dict:
    """The code part of a cache key: ``{"source": source_hash(modules), "libraries": library_versions(...)}``
    of ``libraries`` (the ones a result depends on through others, e.g. ``linear_operator`` under gpytorch)
    and of every library the modules import themselves (:func:`imported_libraries`: a plugin's torch)."""
    return {
        "source": source_hash(modules),
        "libraries": library_versions(set(libraries) | set(imported_libraries(modules))),
    }


# ---- data -----------------------------------------------------------------------------------------


_MEMO: dict = {}  # resolved path -> (stamp, sha256 hex), this process


def _stamp(st: os.stat_result) -> list:
    return [int(st.st_size), int(st.st_mtime_ns), int(st.st_ino), int(st.st_ctime_ns)]


def sha256_file(path: Path) -> str:
    """SHA-256 of a file's full content (read in 1 MiB chunks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def _index_root(index_root) -> Path:
    if index_root is not None:
        return Path(index_root)
    return cache_root()


def _index_path(root: Path, folder: Path) -> Path:
    return root / INDEX_FOLDER / f"{hashlib.sha256(str(folder).encode()).hexdigest()[:24]}.json"


def _is_digest(value) -> bool:
    return isinstance(value, str) and len(value) == 64


def _is_name_list(value) -> bool:
    return isinstance(value, list) and all(isinstance(v, str) for v in value)


def _is_code_value(value) -> bool:
    return _is_digest(value) or _is_name_list(value)


def _read_index(path: Path, folder: Path, valid=_is_digest) -> dict:
    """``{file name: [size, mtime_ns, ino, ctime_ns, value]}`` from an index file, each value a digest (or
    what ``valid`` accepts); an unreadable, foreign or malformed index (or entry) is ignored: it only costs
    hashing again."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(doc, dict) or doc.get("version") != INDEX_VERSION or doc.get("folder") != str(folder):
        return {}
    files = doc.get("files")
    if not isinstance(files, dict):
        return {}
    out = {}
    for name, e in files.items():
        if (
            isinstance(e, list)
            and len(e) == 5
            and all(isinstance(v, int) and not isinstance(v, bool) for v in e[:4])
            and valid(e[4])
        ):
            out[name] = e
    return out


def _write_index(path: Path, folder: Path, files: dict, valid=_is_digest) -> None:
    """Write the index atomically (temporary file in the same folder, then one rename), merged with what
    another process wrote meanwhile. A failed write only costs hashing again next time."""
    try:
        merged = {**_read_index(path, folder, valid), **files}
        _write_json(path, {"version": INDEX_VERSION, "folder": str(folder), "files": merged})
    except OSError:
        pass


def _write_json(path: Path, doc: dict) -> None:
    """Write ``doc`` as JSON atomically: a temporary file in the same folder (created if needed), then one
    rename; the temporary file is removed if the write fails. Raises OSError."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def file_digests(paths, index_root=None) -> dict:
    """Full-content SHA-256 (hex) of each file, each read and hashed only when its (size, mtime_ns,
    inode, ctime_ns) is not in this process's memo nor in the on-disk index under ``index_root``
    (default: the cache root).

    Returns
    -------
    dict
        ``Path`` (as given) -> hex digest.

    Raises
    ------
    tcp.core.errors.InputError
        A file cannot be read.
    """

    out: dict[Path, str] = {}
    todo: dict[Path, list[tuple[Path, Path, list]]] = {}
    for p in paths:
        p = Path(p)
        try:
            real = p.resolve()
            stamp = _stamp(real.stat())
        except OSError as e:
            raise InputError(p, f"cannot read it for its content hash: {e.strerror or e}") from None
        hit = _MEMO.get(str(real))
        if hit is not None and hit[0] == stamp:
            out[p] = hit[1]
        else:
            todo.setdefault(real.parent, []).append((p, real, stamp))
    if not todo:
        return out
    root = _index_root(index_root)
    for folder, items in todo.items():
        ipath = _index_path(root, folder)
        index = _read_index(ipath, folder)
        new = {}
        for p, real, stamp in items:
            entry = index.get(real.name)
            if entry is not None and entry[:4] == stamp:
                digest = entry[4]
            else:
                try:
                    digest = sha256_file(real)
                except OSError as err:
                    raise InputError(p, f"cannot read it for its content hash: {err.strerror or err}") from None
                new[real.name] = [*stamp, digest]
            _MEMO[str(real)] = (stamp, digest)
            out[p] = digest
        if new:
            _write_index(ipath, folder, new)
    return out


def file_digest(path, index_root=None) -> str:
    """Full-content SHA-256 (hex) of one file, remembered as :func:`file_digests` says."""
    return file_digests([path], index_root)[Path(path)]


def tree_files(root) -> list[Path]:
    """Every regular file under the folder ``root`` (symbolic links followed, each real folder once),
    less hidden names (a leading ``.``, at any depth), sorted by relative path."""
    root = Path(root)
    out, seen = [], set()
    for dirpath, dirnames, filenames in os.walk(root, followlinks=True):
        real = os.path.realpath(dirpath)
        if real in seen:
            dirnames[:] = []
            continue
        seen.add(real)
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in filenames:
            f = Path(dirpath) / name
            if not name.startswith(".") and f.is_file():
                out.append(f)
    return sorted(out, key=lambda f: f.relative_to(root).as_posix())


def files_hash(files, root=None, index_root=None) -> str:
    """SHA-256 (hex) over the names (relative to ``root`` when given) and full-content digests of ``files``."""
    files = list(files)
    digests = file_digests(files, index_root)
    h = hashlib.sha256()
    for f in files:
        name = Path(f).relative_to(root).as_posix() if root is not None else Path(f).name
        h.update(f"{name}:{digests[Path(f)]}\n".encode())
    return h.hexdigest()
