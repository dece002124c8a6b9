"""Trainable descriptors' features: fitted on the training split, every row's features cached keyed by the split.

A *trainable* descriptor (``descriptor.trainable``, e.g. the CNN of ``plugins/cnn``) has no features before
the split: the per-run cache keeps the ROI patches instead (:mod:`tcp.data.featurecache`),
:class:`tcp.data.samples.Samples` carries them in ``patches`` with ``X`` all NaN, and :func:`trained_features`
fits the descriptor on the training rows, transforms every row and caches the result keyed by the split as
well (``<cache>/trained/<key>.npz``: features, fitted state, fit report; one file written atomically). The
stage's ``fit_transform_training`` (:class:`tcp.stages.descriptor.TrainableDescriptor`) gives the training
rows their features (the CNN with ``cross_fit``: out of fold), and ``transform`` gives the others theirs.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np

from tcp.core.buildonce import DamagedEntry, build_once
from tcp.core.cachekey import cache_root
from tcp.data.featurecache import feature_code, stage_key, upstream_configs
from tcp.data.samples import Samples, combined_names
from tcp.stages.descriptor import TrainableDescriptor, as_trainable

TRAINED_CACHE_VERSION = "1"


def descriptor_features(descriptor, patches, combine="none") -> np.ndarray:
    """Features of samples' patches: ``(n, d)`` per ROI, or per frame ``(n, 2d)`` (concat) / ``(n, d)`` (max)."""
    if combine == "none":
        return descriptor.transform(patches)
    n = patches.shape[0]
    return _per_sample(descriptor.transform(patches.reshape(n * 2, *patches.shape[2:])), n, combine)


def _per_sample(per_roi, n, combine) -> np.ndarray:
    """Per-ROI features (2n, d) of n combined samples (rows 2i, 2i + 1: frame i's ROIs) -> (n, 2d) or (n, d)."""
    per_side = np.asarray(per_roi).reshape(n, 2, -1)
    return per_side.reshape(n, -1) if combine == "concat" else per_side.max(axis=1)


def _trainable(descriptor) -> TrainableDescriptor:
    """``descriptor`` as the trainable stage it must be here; ``ValueError`` naming it where it is not."""
    trainable = as_trainable(descriptor)
    if trainable is None:
        raise ValueError(
            f"descriptor {type(descriptor).__qualname__} is not trainable (its trainable is False): "
            "it has no fit on the training split"
        )
    return trainable


def _training_inputs(samples: Samples, train, combine):
    """(patches, y, groups) per ROI of the training rows; both ROIs of a combined sample get the frame's target."""
    train = np.asarray(train, dtype=bool)
    if train.shape != (len(samples),):
        raise ValueError(f"train mask must have shape ({len(samples)},), got shape {train.shape}")
    if samples.patches is None:
        raise ValueError("these samples carry no patches: they were built for a descriptor that is not trainable")
    P, y, g = samples.patches[train], samples.y[train], samples.group[train]
    if combine != "none":
        P = P.reshape(P.shape[0] * 2, *P.shape[2:])
        y, g = np.repeat(y, 2), np.repeat(g, 2)
    return P, y, g


def fit_descriptor(descriptor, samples: Samples, train, combine="none", progress=False):
    """Fit a trainable descriptor on the training rows' patches and targets only (both ROIs of a
    combined sample get the frame's target); returns the descriptor."""
    P, y, g = _training_inputs(samples, train, combine)
    return _trainable(descriptor).fit(P, y, groups=g, progress=progress)


def train_membership_hash(samples: Samples, train) -> str:
    """Which rows trained a stage, and on which targets: frame keys, sides and y of the training rows."""
    train = np.asarray(train, dtype=bool)
    h = hashlib.sha256()
    h.update("\n".join(f"{g}:{s}" for g, s in zip(samples.group[train], samples.side[train])).encode())
    h.update(np.ascontiguousarray(samples.y[train], dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


def trained_cache_key(stages, stage_cfgs, pairing_cfg, data_fingerprint, split_cfg, samples, train) -> str:
    """Key of a trainable descriptor's cached features: data, upstream configs, descriptor config, split
    config and the training rows (:func:`train_membership_hash`)."""
    desc = stages["descriptor"]
    return stage_key(
        {
            "version": TRAINED_CACHE_VERSION,
            "data": data_fingerprint,
            **upstream_configs(stages, stage_cfgs, pairing_cfg),
            "combine": pairing_cfg.get("combine", "none"),
            "descriptor": stage_cfgs["descriptor"],
            "descriptor_class": f"{type(desc).__module__}.{type(desc).__qualname__}",
            "descriptor_version": str(_trainable(desc).version),
            "split": split_cfg,
            "train": train_membership_hash(samples, train),
            "code": feature_code(stages),
        }
    )


def trained_features(samples: Samples, descriptor, train, key: str | None = None, combine="none", progress=False):
    """Fit a trainable descriptor on the training rows, features of every row (:func:`_fit_trained`: the
    training rows' from ``fit_transform_training`` where the stage has it); cached under ``key``.

    Parameters
    ----------
    samples : Samples
        With ``patches`` (built for this trainable descriptor).
    descriptor : the trainable stage (unfitted; fitted or restored in place)
    train : (n,) bool
        The training rows: the only ones whose patches and targets the stage sees.
    key : str, optional
        :func:`trained_cache_key`; None: no cache.
    combine : {'none', 'concat', 'max'}

    Returns
    -------
    samples : Samples
        With ``X`` filled and the descriptor's feature names.
    info : dict
        ``cache`` ("hit", "miss" or "off"), ``fit`` (the stage's ``fit_info``), ``time_s``.
    """
    t0 = time.perf_counter()
    descriptor = _trainable(descriptor)
    use_cache = key is not None
    path = cache_root() / "trained" / f"{key}.npz" if use_cache else None
    if not use_cache:
        X, fit_info = _fit_trained(descriptor, samples, train, combine, progress)
    else:

        def fit_and_store(tmp: Path):
            X, fit_info = _fit_trained(descriptor, samples, train, combine, progress)
            arrays = {f"state/{k}": np.asarray(v) for k, v in descriptor.state_arrays().items()}
            arrays.update(X=np.asarray(X, np.float64), fit_info=np.array(json.dumps(fit_info, default=float)))
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)  # type: ignore[arg-type]  # numpy's stubs type every ** value as allow_pickle's bool
            return X, fit_info

        # concurrent jobs fitting the same split wait for one fit; the entry appears complete or not at all
        found, hit = build_once(
            path,
            fit_and_store,
            read=lambda p: _read_trained(p, descriptor, samples, combine),
            check=None,
            what="trained-feature cache entry",
            damaged="unusable",
            then="refitting",
        )
        if hit:
            out, fit_info = found
            return out, {"cache": "hit", "fit": fit_info, "time_s": time.perf_counter() - t0, "key": key}
        X, fit_info = found
    out = samples.with_features(X, combined_names(descriptor.feature_names(), combine))
    return out, {
        "cache": "miss" if use_cache else "off",
        "fit": fit_info,
        "time_s": time.perf_counter() - t0,
        "key": key,
    }


def _fit_trained(descriptor, samples, train, combine, progress):
    """Fit the trainable descriptor on the training rows; (features of every row, its fit_info).

    The stage's ``fit_transform_training(patches, y, groups=, progress=)`` returns the features of the
    training rows (e.g. a cross-fitted CNN's out of fold: each from a model that did not see the row), and
    ``transform`` gives the other rows theirs.
    """
    train = np.asarray(train, dtype=bool)
    P, y, g = _training_inputs(samples, train, combine)
    per_roi = np.asarray(descriptor.fit_transform_training(P, y, groups=g, progress=progress), dtype=np.float64)
    if per_roi.ndim != 2 or per_roi.shape[0] != P.shape[0]:
        raise ValueError(
            f"{type(descriptor).__qualname__}.fit_transform_training returned features of shape "
            f"{per_roi.shape}, expected ({P.shape[0]}, d): one row per training patch"
        )
    X_train = per_roi if combine == "none" else _per_sample(per_roi, int(train.sum()), combine)
    X_rest = descriptor_features(descriptor, samples.patches[~train], combine)
    X = np.empty((len(samples), X_train.shape[1]), dtype=np.float64)
    X[train], X[~train] = X_train, X_rest
    return X, dict(descriptor.fit_info or {})


def _read_trained(path: Path, descriptor, samples, combine):
    """(samples with the features, fit_info) of a trained-feature cache entry, the descriptor's state
    restored from it (the whole ``.npz`` is read: each member's CRC-32 checked). An entry that is unusable,
    unreadable or stale (e.g. another version) raises :class:`DamagedEntry`: it is then reported, refitted
    and replaced (:func:`tcp.core.buildonce.build_once`)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            X = z["X"]
            fit_info = json.loads(str(z["fit_info"][()]))
            state = {k[len("state/") :]: z[k] for k in z.files if k.startswith("state/")}
        descriptor.load_state(state)
        return samples.with_features(X, combined_names(descriptor.feature_names(), combine)), fit_info
    except Exception as e:  # a damaged entry costs a refit, never a wrong feature
        raise DamagedEntry(f"{type(e).__name__}: {e}") from e
