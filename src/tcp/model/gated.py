"""The TNUD-gated model: one regressor per terrain class, plus the pooled baseline (SPEC §7).

Each training sample carries its TNUD label (``non_uniform``: False = uniform, True = non-uniform).
:meth:`GatedModel.fit` fits one regressor on each class's samples and one *pooled* regressor on all of
them (the no-TNUD baseline); a class with fewer than ``min_class_samples`` training samples gets no
regressor of its own, its samples go to the pooled one, and ``model.fallbacks`` records why.

Saved models are one ``.npz`` file: the regressors' arrays, and one JSON document (the ``__meta__``
entry, a unicode array) holding every scalar, the regressor class paths, the tcp version and the caller's
``meta`` (e.g. the stage configs). Nothing is pickled; :meth:`GatedModel.load` reads with
``allow_pickle=False``, checks the file's format version (:func:`format_version`: ``format`` is
``"tcp.gated_model/<N>"``, :data:`FORMAT_VERSION` is what this tcp writes, :data:`READABLE_VERSIONS` what
it reads) and checks each regressor's class and options against the registered stages
(:func:`check_regressor_entry`) before it imports anything.

A model whose features come from a *trainable* descriptor (e.g. ``plugins/cnn``) carries that
descriptor's fitted state too (:meth:`GatedModel.attach_descriptor`): its class, config, fit report and
named arrays (``descriptor/<name>`` entries), so ``tcp predict`` rebuilds the stage from the config and
restores its weights with :meth:`GatedModel.restore_descriptor`.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Callable, cast

import numpy as np

import tcp
from tcp.core import plugins
from tcp.core.cachekey import FIT_LIBRARIES, code_key, fit_modules
from tcp.core.contracts import MODEL_FORMAT_NAME, MODEL_FORMAT_VERSION, MODEL_READABLE_VERSIONS
from tcp.core.errors import ConfigError, InputError
from tcp.gp.predictive import Prediction
from tcp.core.buildonce import DamagedEntry, build_once
from tcp.core.io import atomic_path
from tcp.model.archive import ModelArchive, array_names
from tcp.model.evaluation import OPTIONAL_PAIRS, prediction_arrays
from tcp.stages.descriptor import DescriptorState
from tcp.stages.regressor import Regressor
from tcp.core.plugins import resolve_class
from tcp.core.protocols import missing_members

CLASSES = ("uniform", "non_uniform")
"""Class names, indexed by the TNUD label (0 = uniform, 1 = non-uniform)."""
POOLED = "pooled"
FORMAT_NAME = MODEL_FORMAT_NAME
FORMAT_VERSION = MODEL_FORMAT_VERSION
"""The version of the model file this tcp writes (:data:`tcp.core.contracts.MODEL_FORMAT_VERSION`)."""
READABLE_VERSIONS = MODEL_READABLE_VERSIONS
"""The model file versions this tcp reads (:data:`tcp.core.contracts.MODEL_READABLE_VERSIONS`)."""
FORMAT = f"{FORMAT_NAME}/{FORMAT_VERSION}"
_META_KEY = "__meta__"
_ARRAY_TAG = "__ndarray__"


class GatedModel:
    """TNUD-gated regressors with a pooled fallback and baseline.

    Parameters
    ----------
    regressor_factory : callable
        Zero-argument callable that returns a fresh, unfitted regressor (the ``regressor`` stage
        contract, :class:`tcp.stages.regressor.Regressor`); e.g. a Hydra ``_partial_`` instantiation.
        Not needed for a model obtained from :meth:`load`.
    min_class_samples : int
        A class with fewer training samples falls back to the pooled regressor.

    Attributes
    ----------
    regressors : dict
        ``"pooled"`` and each class that has its own regressor -> the fitted regressor.
    fallbacks : dict
        Class name -> reason, for each class routed to the pooled regressor.
    n_train : dict
        ``"uniform"``, ``"non_uniform"``, ``"pooled"`` -> number of training samples.
    meta : dict
        What :meth:`save` was given (after :meth:`load`); empty otherwise.
    tcp_version : str or None
        The tcp version that saved a loaded model.
    descriptor_state : dict or None
        A trainable descriptor's fitted state (:meth:`attach_descriptor`): ``class`` (dotted path),
        ``config`` (its stage config), ``fit_info`` and ``arrays`` (name -> ndarray, the stage's
        ``state_arrays()``). None for a fixed descriptor.
    """

    def __init__(
        self,
        regressor_factory: Callable[[], object] | None = None,
        min_class_samples: int = 10,
        gated: bool = True,
        fit_cache: "FitCache | None" = None,
    ):
        if int(min_class_samples) < 1:
            raise ValueError(f"min_class_samples must be >= 1, got {min_class_samples}")
        self.regressor_factory = regressor_factory
        self.min_class_samples = int(min_class_samples)
        self.gated = bool(gated)  # False (tnud=none): only the pooled regressor is fitted
        self.regressors: dict = {}
        self.fallbacks: dict[str, str] = {}
        self.n_train: dict[str, int] = {}
        self.meta: dict = {}
        self.tcp_version: str | None = None  # of the tcp that wrote a loaded model
        self.descriptor_state: dict | None = None  # a trainable descriptor's fitted state (attach_descriptor)
        self.fit_cache = fit_cache
        self.fit_cache_hits: list[str] = []  # the regressors read from the fit cache instead of fitted

    # -- fit / predict ------------------------------------------------------------------------------

    def _new_regressor(self):
        if self.regressor_factory is None:
            raise RuntimeError("GatedModel has no regressor_factory (a loaded model predicts but does not refit)")
        return self.regressor_factory()

    def fit(self, X, y, non_uniform) -> "GatedModel":
        """Fit the pooled regressor on all samples and one regressor per class on its own samples.

        Parameters
        ----------
        X : (n, d) array_like of float
        y : (n,) array_like of float
        non_uniform : (n,) array_like of bool (or 0/1)
            TNUD label of each sample.
        """
        X = _as_2d(X)
        y = np.asarray(y, dtype=np.float64)
        if y.ndim != 1 or y.shape[0] != X.shape[0]:
            raise ValueError(f"y must have shape ({X.shape[0]},) to match X, got shape {y.shape}")
        label = _as_labels(non_uniform, X.shape[0])
        self.fit_cache_hits = []
        regressors = {POOLED: self._fit_one(POOLED, X, y)}
        fallbacks = {}
        n_train = {POOLED: int(X.shape[0])}
        for k, name in enumerate(CLASSES if self.gated else ()):
            mask = label == k
            n_train[name] = int(mask.sum())
            if n_train[name] < self.min_class_samples:
                fallbacks[name] = (
                    f"{n_train[name]} training sample(s) < min_class_samples={self.min_class_samples}; "
                    f"routed to the pooled regressor"
                )
                continue
            regressors[name] = self._fit_one(name, X[mask], y[mask])
        self.regressors, self.fallbacks, self.n_train = regressors, fallbacks, n_train
        return self

    def _fit_one(self, name, X, y):
        """A regressor fitted on (X, y): from the fit cache when it holds this fit, else fitted (and stored)."""
        if self.fit_cache is None:
            return self._new_regressor().fit(X, y)
        reg, hit = self.fit_cache.get_or_fit(X, y, lambda: self._new_regressor().fit(X, y))
        if hit:
            self.fit_cache_hits.append(name)
        return reg

    def regressor_for(self, class_name: str):
        """The fitted regressor that predicts samples of ``class_name`` (its own, or the pooled one)."""
        if class_name not in CLASSES:
            raise ValueError(f"class {class_name!r} is unknown; allowed: {list(CLASSES)}")
        self._require_fitted()
        return self.regressors.get(class_name, self.regressors[POOLED])

    def predict(self, X, non_uniform) -> Prediction:
        """Predict each sample with the regressor of its TNUD class.

        Parameters
        ----------
        X : (m, d) array_like of float
        non_uniform : (m,) array_like of bool (or 0/1)

        Returns
        -------
        Prediction
            ``mean``, ``std_f``, ``std_y`` (and ``q05``, ``q95`` where every regressor used gives them),
            each ``(m,)`` float64, in the order of ``X``.
        """
        self._require_fitted()
        X = _as_2d(X)
        label = _as_labels(non_uniform, X.shape[0])
        m = X.shape[0]
        out = {f: np.full(m, np.nan) for f in ("mean", "std_f", "std_y", "q05", "q95", "z_mean", "z_std")}
        missing = set()
        transforms = set()
        for k, name in enumerate(CLASSES):
            mask = label == k
            if mask.any():
                pred = self.regressor_for(name).predict(X[mask])
                transforms.add(pred.transform)
                for f, value in prediction_arrays(pred).items():
                    if value is None:
                        missing.add(f)
                    else:
                        out[f][mask] = value
        # an optional field one regressor lacks is dropped for the whole prediction
        dropped = {f for pair in OPTIONAL_PAIRS if missing & set(pair) for f in pair}
        transform = transforms.pop() if len(transforms) == 1 else "none"
        if transform == "none" or "z_mean" in dropped:
            transform, dropped = "none", dropped | {"z_mean", "z_std"}
        optional = {f: None if f in dropped else out[f] for f in ("q05", "q95", "z_mean", "z_std")}
        return Prediction(mean=out["mean"], std_f=out["std_f"], std_y=out["std_y"], **optional, transform=transform)

    def predict_pooled(self, X) -> Prediction:
        """Predict every sample with the pooled (no-TNUD) regressor."""
        self._require_fitted()
        X = _as_2d(X)
        if X.shape[0] == 0:
            return Prediction(np.empty(0), np.empty(0), np.empty(0))
        return self.regressors[POOLED].predict(X)

    def info(self) -> dict:
        """Scalars to log: sample counts, fallbacks, and each regressor's ``info()`` prefixed by its name."""
        self._require_fitted()
        out = {"min_class_samples": self.min_class_samples}
        for name in (*CLASSES, POOLED):
            out[f"n_train_{name}"] = self.n_train.get(name, 0)
        for name in CLASSES:
            out[f"fallback_{name}"] = name in self.fallbacks
        for name, reg in self.regressors.items():
            for key, value in reg.info().items():
                out[f"{name}.{key}"] = value
        return out

    # -- a trainable descriptor's state ---------------------------------------------------------------

    def attach_descriptor(self, descriptor, config: dict) -> None:
        """Keep a fitted trainable descriptor's state with the model (saved in ``model.npz``).

        Parameters
        ----------
        descriptor
            A fitted stage with ``state_arrays() -> dict[str, ndarray]`` (plain, non-object arrays).
        config : dict
            Its stage config (with ``_target_``), from which :meth:`restore_descriptor`'s caller rebuilds it.
        """
        if missing_members(descriptor, DescriptorState):
            raise ValueError(
                f"descriptor {type(descriptor).__qualname__} has no state_arrays()/load_state(arrays): "
                "its fitted state cannot be saved with the model"
            )
        arrays = {str(k): np.asarray(v) for k, v in descriptor.state_arrays().items()}
        bad = [k for k, v in arrays.items() if v.dtype.hasobject]
        if bad:
            raise ValueError(f"descriptor state arrays {bad} are object arrays, which cannot be saved without pickle")
        self.descriptor_state = {
            "class": f"{type(descriptor).__module__}.{type(descriptor).__qualname__}",
            "config": dict(config),
            "fit_info": dict(descriptor.fit_info or {}),
            "arrays": arrays,
        }

    def restore_descriptor(self, descriptor):
        """Load the carried state into ``descriptor`` (built from ``descriptor_state["config"]``); returns it.

        Raises
        ------
        ValueError
            The model carries no descriptor state, or it was saved by another descriptor class.
        """
        state = self.descriptor_state
        if not state:
            raise ValueError(
                f"the model carries no fitted state for the trainable descriptor {type(descriptor).__qualname__}; "
                "retrain it with a tcp that saves descriptor state"
            )
        have = f"{type(descriptor).__module__}.{type(descriptor).__qualname__}"
        if state["class"] != have:
            raise ValueError(f"the model's descriptor state was saved by {state['class']}, not {have}")
        descriptor.load_state(state["arrays"])
        return descriptor

    def _require_fitted(self):
        if POOLED not in self.regressors:
            raise RuntimeError("GatedModel is not fitted: call fit(X, y, non_uniform) or GatedModel.load(path)")

    # -- save / load --------------------------------------------------------------------------------

    def save(self, path, meta: dict | None = None) -> Path:
        """Write the fitted model to one ``.npz`` file (atomically: temporary file, then rename).

        Parameters
        ----------
        path : str or Path
        meta : dict, optional
            JSON-serialisable metadata to keep with the model (e.g. the stage configs).
        """
        self._require_fitted()
        states = {
            name: (f"{type(reg).__module__}.{type(reg).__qualname__}", reg.get_state())
            for name, reg in self.regressors.items()
        }
        return write_model_file(
            path,
            states,
            min_class_samples=self.min_class_samples,
            n_train=self.n_train,
            fallbacks=self.fallbacks,
            meta=dict(meta if meta is not None else self.meta),
            descriptor_state=self.descriptor_state,
        )

    @classmethod
    def load(cls, path) -> "GatedModel":
        """Read a model written by :meth:`save` (no pickle); the result predicts but has no factory.

        Only the entries the document names are read, each array's header checked before its data, the document's
        size and depth and the arrays' total size bounded (:mod:`tcp.model.archive`): a refused file raises
        :class:`tcp.model.archive.ModelFileError`, one line naming the file and the entry."""
        path = Path(path)
        with ModelArchive(path, _META_KEY) as archive:  # bounded: only the named entries, each header checked first
            document = archive.document()
            format_version(document, path)
            arrays = archive.arrays(array_names(document, _ARRAY_TAG))
        model = cls(regressor_factory=None, min_class_samples=document["min_class_samples"])
        if not isinstance(document.get("regressors"), dict):
            raise InputError(path, "field 'regressors' must be a mapping of regressor name -> class and state")
        stages = plugins.discover_stages()
        for name, entry in document["regressors"].items():
            check_regressor_entry(entry, path, f"regressors.{name}", stages)  # before any class is imported
            reg_cls = _resolve_regressor(entry["class"], path)
            model.regressors[name] = reg_cls.from_state(_decode(entry["state"], arrays))
        if POOLED not in model.regressors:
            raise ValueError(f"{path}: the model file has no pooled regressor")
        model.n_train = {k: int(v) for k, v in document["n_train"].items()}
        model.fallbacks = dict(document["fallbacks"])
        model.meta = _decode(document["meta"], arrays)
        model.tcp_version = document.get("tcp_version")
        if document.get("descriptor") is not None:
            state = _decode(document["descriptor"], arrays)
            if not isinstance(state, dict) or not {"class", "config", "arrays"} <= set(state):
                raise ValueError(f"{path}: the model's descriptor state lacks 'class', 'config' or 'arrays'")
            model.descriptor_state = state
        return model


class FitCache:
    """Fitted regressors on disk, keyed by the regressor's config and the exact training arrays.

    A fit is a deterministic function of its config and its data (seeded), so a sweep that meets the same
    training set with the same regressor again — the pooled GP at every CD gate, a class whose samples
    did not change, a rerun — reads the fit instead of repeating it. One ``.npz`` per fit in ``root``,
    written atomically in the model file's own pickle-free encoding; an unreadable entry is refitted.

    Parameters
    ----------
    root : Path
        The cache folder (``<cache>/fits``).
    config : dict
        The regressor's resolved stage config (kernel included): part of every key.
    """

    def __init__(self, root, config: dict):
        self.root = Path(root)

        # the code a fit depends on (the regressors, the state encoding, a plugin regressor's package, the
        # numerical libraries), not tcp.__version__, which an editable install never changes
        code = code_key(fit_modules(config), FIT_LIBRARIES)
        self._config = json.dumps({"format": FORMAT, "code": code, "config": config}, sort_keys=True, default=str)

    def key(self, X, y) -> str:
        import hashlib

        h = hashlib.sha256(self._config.encode())
        for a in (np.ascontiguousarray(X, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64)):
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
        return h.hexdigest()[:24]

    def _read(self, path: Path):
        try:
            with np.load(path, allow_pickle=False) as z:
                document = json.loads(str(z[_META_KEY][()]))
                arrays = {k: z[k] for k in z.files if k != _META_KEY}
            check_regressor_entry(document, path, "fit", plugins.discover_stages())
            return _resolve_regressor(document["class"], path).from_state(_decode(document["state"], arrays))
        except Exception as e:  # a damaged entry costs a refit, never a wrong model
            raise DamagedEntry(str(e)) from e

    def get(self, X, y):
        """The cached fit of (X, y), or None: none there, or unreadable (with a warning)."""
        path = self.root / f"{self.key(X, y)}.npz"
        if not path.is_file():
            return None
        try:
            return self._read(path)
        except DamagedEntry as e:
            import warnings

            warnings.warn(f"fit cache entry {path} is unreadable ({e}); refitting", stacklevel=2)
            return None

    def get_or_fit(self, X, y, fit):
        """The cached fit of (X, y), else ``fit()`` stored; returns (regressor, hit).

        Built once (:func:`tcp.core.buildonce.build_once`): concurrent fits of the same entry (the pooled GP
        of every job of a parallel sweep) wait on the entry's file lock, one fits, the others then read its
        result; an unreadable entry is reported, removed and refitted.
        """

        def fit_and_store(tmp: Path):
            reg = fit()
            _save_npz(tmp, self._arrays(reg))
            return reg

        # no manifest: reading an entry whole checks it (each .npz member's CRC-32, the document, the state)
        return build_once(
            self.root / f"{self.key(X, y)}.npz",
            fit_and_store,
            read=self._read,
            check=None,
            what="fit cache entry",
            damaged="unreadable",
            then="refitting",
        )

    def put(self, X, y, regressor) -> Path:
        path = self.root / f"{self.key(X, y)}.npz"
        _write_npz(path, self._arrays(regressor))
        return path

    @staticmethod
    def _arrays(regressor) -> dict:
        """A fitted regressor as the arrays of its cache entry (the model file's encoding)."""
        arrays: dict[str, np.ndarray] = {}
        document = {
            "class": f"{type(regressor).__module__}.{type(regressor).__qualname__}",
            "state": _encode(regressor.get_state(), "state", arrays),
        }
        arrays[_META_KEY] = np.array(json.dumps(document))
        return arrays


# ---- helpers --------------------------------------------------------------------------------------


def write_model_file(
    path, states: dict, min_class_samples: int, n_train: dict, fallbacks: dict, meta: dict, descriptor_state=None
) -> Path:
    """Write a model file from regressor states (atomically: temporary file, then rename); what
    :meth:`GatedModel.save` writes, for a caller that holds states rather than fitted regressors (the online
    learner's snapshots, :mod:`tcp.online.learner`).

    Parameters
    ----------
    path : str or Path
    states : dict
        Regressor name (``"pooled"``, a class name) -> ``(class path, state)``: the regressor class that
        :meth:`GatedModel.load` rebuilds it with (``from_state``) and its ``get_state()`` document.
    min_class_samples, n_train, fallbacks, meta, descriptor_state
        As the attributes of :class:`GatedModel`.
    """
    if POOLED not in states:
        raise ValueError("a model file needs a pooled regressor")
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    regressors = {name: {"class": cls, "state": _encode(state, name, arrays)} for name, (cls, state) in states.items()}
    document = {
        "format": FORMAT,
        "tcp_version": tcp.__version__,
        "min_class_samples": int(min_class_samples),
        "n_train": dict(n_train),
        "fallbacks": dict(fallbacks),
        "regressors": regressors,
        "meta": _encode(dict(meta), "meta", arrays),
    }
    if descriptor_state is not None:
        document["descriptor"] = _encode(descriptor_state, "descriptor", arrays)
    try:
        text = json.dumps(document)
    except TypeError as e:
        raise ValueError(f"model metadata is not JSON-serialisable: {e}") from None
    arrays[_META_KEY] = np.array(text)
    _write_npz(path, arrays)
    return path


def _write_npz(path: Path, arrays: dict) -> None:
    """``np.savez`` to a temporary file beside ``path``, then one rename: a reader never sees half a file."""

    with atomic_path(path) as tmp:
        _save_npz(tmp, arrays)


def _save_npz(path: Path, arrays: dict) -> None:
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _as_2d(X):
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2:
        raise ValueError(f"X must be a 2-D array (n_samples, n_features), got shape {X.shape}")
    return X


def _as_labels(non_uniform, n):
    a = np.asarray(non_uniform)
    if a.ndim != 1 or a.shape[0] != n:
        raise ValueError(f"non_uniform must have shape ({n},) to match X, got shape {a.shape}")
    if a.dtype != bool:
        if not np.isin(a, (0, 1)).all():
            raise ValueError(
                f"non_uniform must be bool or 0/1 (0 = uniform, 1 = non-uniform), got values {np.unique(a)[:5]}"
            )
    return a.astype(np.int64)


def _encode(value, prefix, arrays):
    """JSON-ready copy of ``value``: numpy arrays go to ``arrays`` under a path key, tagged in place."""
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise ValueError(f"{prefix}: object arrays cannot be saved without pickle")
        key = prefix
        arrays[key] = value
        return {_ARRAY_TAG: key}
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ValueError(f"{prefix}: dictionary keys must be strings, got {k!r}")
            out[k] = _encode(v, f"{prefix}/{k}", arrays)
        return out
    if isinstance(value, (list, tuple)):
        return [_encode(v, f"{prefix}/{i}", arrays) for i, v in enumerate(value)]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _decode(value, arrays):
    if isinstance(value, dict):
        if set(value) == {_ARRAY_TAG}:
            return arrays[value[_ARRAY_TAG]]
        return {k: _decode(v, arrays) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v, arrays) for v in value]
    return value


def format_version(document: dict, source) -> int:
    """The format version of a model file's JSON document, checked to be one this tcp reads.

    Parameters
    ----------
    document : dict
        The model file's ``__meta__`` document; its ``format`` is ``"tcp.gated_model/<version>"``.
    source : str or Path
        The model file (named by the error).

    Returns
    -------
    int
        The version, one of :data:`READABLE_VERSIONS`.

    Raises
    ------
    tcp.core.errors.InputError
        One line: not a tcp model format, or a version this tcp does not read (naming both versions).
    """
    fmt, written_by = document.get("format"), document.get("tcp_version")
    name, _, number = fmt.rpartition("/") if isinstance(fmt, str) else ("", "", "")
    if name != FORMAT_NAME or not re.fullmatch(r"[0-9]+", number):  # ASCII only: "²".isdigit() holds, int("١") == 1
        raise InputError(
            source,
            f"not a tcp model file: format {fmt!r}, expected '{FORMAT_NAME}/<version>' "
            f"(this tcp {tcp.__version__} reads {FORMAT})",
        )
    version = int(number)
    if version not in READABLE_VERSIONS:
        age = "newer" if version > FORMAT_VERSION else "older"
        raise InputError(
            source,
            f"model format version {version} ({fmt}, written by tcp {written_by}) is {age} than "
            f"this tcp {tcp.__version__} reads (format version {FORMAT_VERSION}, {FORMAT}; readable: "
            f"{list(READABLE_VERSIONS)}); install a tcp that reads it or retrain the model",
        )
    return version


def check_regressor_entry(entry, source, where: str, stages=None) -> None:
    """Refuse a saved regressor (``{"class": ..., "state": ...}``) that is not a registered regressor stage.

    Before any class is imported: ``class`` (and the state's own ``class``) must be the ``_target_`` of a
    registered ``regressor`` stage; the state's ``config`` keys must be options of that stage's config
    dataclass; a state ``kernel`` (``{"class", "config"}``) must be a registered ``kernel`` stage with its
    own options; and nothing in the state may hold a ``_target_`` or one of Hydra's special keys.

    Raises
    ------
    tcp.core.errors.ConfigError
        One line naming ``source``, the path ``where`` and the refused class or key.
    """
    source = str(source)
    if not isinstance(entry, dict) or not isinstance(entry.get("state"), dict):
        raise ConfigError(f"{source}: {where}: expected a mapping with 'class' and a 'state' mapping")
    state = entry["state"]
    plugins.check_plain_value(state, source, f"{where}.state")
    for path, kind, dotted, config in (
        (where, "regressor", entry.get("class"), state.get("config")),
        (f"{where}.state.kernel", "kernel", *_kernel_of(state)),
    ):
        if kind == "kernel" and dotted is None and config is None:
            continue
        configs = plugins.registered_configs(kind, stages)
        dotted = plugins.current_target(dotted, configs)  # a class that moved (plugins.LEGACY_TARGETS): its name now
        if not isinstance(dotted, str) or dotted not in configs:
            raise ConfigError(
                f"{source}: {path}: class {dotted!r} is not a registered {kind} stage; registered: {sorted(configs)}"
            )
        if config is None:
            continue
        if not isinstance(config, dict):
            raise ConfigError(f"{source}: {path}: 'config' must be a mapping of options, got {type(config).__name__}")
        fields = [f for f in cast(Any, configs[dotted]).__dataclass_fields__ if f not in ("_target_", "kernel")]
        unknown = [k for k in config if k not in fields]
        if unknown:
            raise ConfigError(
                f"{source}: {path}: unknown option(s) {unknown} of {kind} stage {dotted}; allowed: {fields}"
            )
    if state.get("class") is not None and state["class"] != entry.get("class"):
        raise ConfigError(
            f"{source}: {where}.state: class {state['class']!r} is not the entry's class {entry.get('class')!r}"
        )


def _kernel_of(state: dict) -> tuple:
    kernel = state.get("kernel")
    if kernel is None:
        return None, None
    if not isinstance(kernel, dict):
        return repr(kernel), None
    return kernel.get("class"), kernel.get("config")


def _resolve_regressor(dotted: str, source) -> type[Regressor]:
    try:
        return cast("type[Regressor]", resolve_class(dotted, "regressor", "from_state"))  # checked: it has from_state
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None
