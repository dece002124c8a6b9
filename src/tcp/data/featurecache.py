"""The per-run feature cache: each run's stage outputs stored once, keyed by what they depend on.

Per-run stage outputs (:func:`tcp.data.perframe.process_run`) are cached
(``<cache>/features/<key>/<run>-<fingerprint>.npz``), keyed by the run's content fingerprint and the configs
of the stages that produce them (:func:`feature_cache_dir`) and the code they run (:func:`feature_code`);
:func:`prepare_runs` fills that cache for some runs without forming samples (``tcp prepare``: a share of the
runs per job, :func:`shard_runs`). TNUD's gates (``cd_gate``, ``pixel_gate``, ``scope``) only label the stored
top CD values, so a CD-gate sweep never recomputes an image. A trainable descriptor's entry keeps the ROI
patches, keyed by the upstream configs and the descriptor's ``colour`` only, so changing the network's
options reuses the patches.
"""

from __future__ import annotations

import hashlib
import json
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tcp.core.buildonce import DamagedEntry, build_once
from tcp.core.cachekey import FEATURE_LIBRARIES, cache_root, code_key, feature_modules
from tcp.core.io import safe_name
from tcp.data.perframe import FramePool, awaits_fit, default_workers, process_run
from tcp.data.runlog import RunLog
from tcp.data.sources import fingerprint_runs, read_run

CACHE_VERSION = "3"  # 3: the window speed per frame


def stage_key(cfg: dict, ignore=()) -> str:
    """A short key of a config (less its ``ignore`` keys): the first 16 hex digits of the SHA-256 of its sorted JSON."""
    blob = json.dumps({k: v for k, v in cfg.items() if k not in ignore}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def upstream_configs(stages, stage_cfgs, pairing_cfg) -> dict:
    """The configs the per-frame outputs depend on, less TNUD's label-only gates and ``pairing.combine``."""
    tnud = stages["tnud"]
    return {
        "roi": stage_cfgs["roi"],
        "tnud": {k: v for k, v in stage_cfgs["tnud"].items() if k not in tnud.label_fields},
        "motion": stage_cfgs["motion"],
        "pairing": {k: v for k, v in pairing_cfg.items() if k != "combine"},
    }


def _per_run_key(stages, stage_cfgs, pairing_cfg) -> dict:
    """What the per-run cache is keyed by. A trainable descriptor stores patches, which depend on its
    ``colour`` only, so changing the network's options does not recompute an image."""
    desc = stages["descriptor"]
    descriptor = (
        {"trainable_patches": True, "colour": bool(desc.colour)} if awaits_fit(desc) else stage_cfgs["descriptor"]
    )
    return {
        "version": CACHE_VERSION,
        **upstream_configs(stages, stage_cfgs, pairing_cfg),
        "descriptor": descriptor,
        "code": feature_code(stages),
    }


def feature_code(stages) -> dict:
    """The code the per-run outputs depend on (:func:`tcp.core.cachekey.feature_modules`: the configured
    stages' modules, a plugin's whole package, pairing, the frame loop, run-log and bag reading)."""

    return code_key(feature_modules(stages), FEATURE_LIBRARIES)


def feature_cache_dir(stages, stage_cfgs, pairing_cfg) -> Path:
    """``<cache>/features/<key>``: the folder of the per-run stage outputs of these stages and configs (the
    key of :func:`_per_run_key`), which :func:`tcp.data.dataset.build_samples` and :func:`prepare_runs` share."""
    return cache_root() / "features" / stage_key(_per_run_key(stages, stage_cfgs, pairing_cfg))


def run_cache_file(cache_dir: Path, run: RunLog, path) -> Path:
    """The cache entry of one run log in ``cache_dir``: ``<run name>-<content fingerprint>.npz`` (run.yaml's
    name, sanitised as a path part only; :func:`tcp.data.sources.fingerprint_runs` of the run's files)."""
    return Path(cache_dir) / f"{safe_name(run.name)}-{fingerprint_runs([path])}.npz"


def run_outputs(
    run: RunLog,
    stages: dict,
    pairing_cfg: dict,
    cache_file: Path | None,
    workers=1,
    progress=True,
    read=None,
    pool: FramePool | None = None,
) -> tuple[dict, bool]:
    """One run's stage outputs (:func:`tcp.data.perframe.process_run`) and whether its cache entry held them.

    With a ``cache_file`` (:func:`run_cache_file`), the entry's outputs (``read``, :func:`_cached_run_outputs`),
    else the run's stages run and their outputs are stored there; with None, the stages run and nothing is
    stored (the second value is then False). ``pool``: the build's frame workers, if it shares them.
    """

    def build() -> dict:
        return process_run(run, stages, pairing_cfg, workers=workers, progress=progress, pool=pool)

    if cache_file is None:
        return build(), False
    return _cached_run_outputs(cache_file, build, read=read)


def shard_runs(run_paths, shard: int, shards: int) -> list[Path]:
    """Share ``shard`` of ``shards`` of the run logs: the paths sorted (by their text), then every
    ``shards``-th from the ``shard``-th (``sorted[shard::shards]``). The shares of ``0 .. shards - 1``
    partition the runs, and every job of a sweep computes the same ones.

    Raises
    ------
    ValueError
        ``shards < 1`` or ``shard`` not in ``[0, shards)``.
    """
    ints = all(isinstance(v, int) and not isinstance(v, bool) for v in (shard, shards))
    if not (ints and shards >= 1 and 0 <= shard < shards):
        raise ValueError(f"shard {shard!r} of {shards!r}: expected integers with shards >= 1 and 0 <= shard < shards")
    return sorted((Path(p) for p in run_paths), key=str)[shard::shards]


@dataclass(frozen=True)
class PreparedRun:
    """One run log's feature-cache entry after :func:`prepare_runs`."""

    run: str  # the run's name (run.yaml)
    path: str  # its run-log folder or bag
    status: str  # "built": this process ran the stages and wrote the entry | "cached": it was there already
    frames: int  # frames of the run log (before pairing)
    seconds: float  # wall time of the run: reading, fingerprint, and the stages where it was built
    cache_file: str


def prepare_runs(
    run_paths, stages: dict, stage_cfgs: dict, pairing_cfg: dict, workers=None, progress=True
) -> list[PreparedRun]:
    """Fill the per-run stage-output cache of :func:`tcp.data.dataset.build_samples` for ``run_paths``, forming
    no samples.

    Each run gets exactly the entry :func:`~tcp.data.dataset.build_samples` with the same arguments reads (the
    same key and file name), built under its file lock (:func:`_cached_run_outputs`): jobs that need the same
    entry at the same time build it once. A run whose entry exists is only fingerprinted; its frame count is
    read from the entry.

    Parameters
    ----------
    run_paths : list of Path
        Run-log folders or bags (e.g. one job's :func:`shard_runs`).
    stages, stage_cfgs, pairing_cfg, workers, progress
        As for :func:`tcp.data.dataset.build_samples`.

    Returns
    -------
    list of PreparedRun
        In the order of ``run_paths``.
    """
    workers = default_workers() if workers is None else workers
    cache_dir = feature_cache_dir(stages, stage_cfgs, pairing_cfg)
    done = []
    with FramePool(stages) as pool:
        for path in run_paths:
            done.append(_prepare_run(path, stages, pairing_cfg, cache_dir, workers, progress, pool))
    return done


def _prepare_run(path, stages, pairing_cfg, cache_dir, workers, progress, pool) -> PreparedRun:
    """:func:`prepare_runs` of one run log."""
    t0 = time.perf_counter()
    run = read_run(path)
    cache_file = run_cache_file(cache_dir, run, path)
    out, hit = run_outputs(
        run, stages, pairing_cfg, cache_file, workers=workers, progress=progress, read=_read_frame_count, pool=pool
    )
    return PreparedRun(
        run=run.name,
        path=str(path),
        status="cached" if hit else "built",
        frames=int(out["n_frames"]),
        seconds=time.perf_counter() - t0,
        cache_file=str(cache_file),
    )


def _read_frame_count(cache_file: Path) -> dict:
    """``{"n_frames": ...}`` of a cache entry, reading that array only."""
    with np.load(cache_file, allow_pickle=False) as z:
        return {"n_frames": z["n_frames"]}


def _cached_run_outputs(cache_file: Path, build, read=None) -> tuple[dict, bool]:
    """A run's stage outputs from ``cache_file``, else ``build()`` stored there; returns (outputs, hit).

    Built once (:func:`tcp.core.buildonce.build_once`): concurrent builders (the jobs of a parallel sweep)
    wait on the entry's file lock, one builds, the others then read its result; the file appears complete,
    in one rename, or not at all, with a manifest (``<entry>.manifest.json``: its size and SHA-256) that every
    read checks first. A damaged entry (truncated, altered, unreadable) is reported, removed and rebuilt.
    ``read`` reads an existing entry (default :func:`_read_run_outputs`: all of it).
    """
    read = _read_run_outputs if read is None else read

    def write(tmp: Path) -> dict:
        out = build()
        with open(tmp, "wb") as f:
            np.savez(f, **out)
        return out

    return build_once(cache_file, write, read=_damage_as(read), check="sha256", what="feature cache entry")


def _damage_as(read):
    """``read`` with the errors of an unreadable ``.npz`` (a bad zip, a missing array) as :class:`DamagedEntry`."""

    def checked(cache_file: Path):
        try:
            return read(cache_file)
        except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as e:
            raise DamagedEntry(f"{type(e).__name__}: {e}") from e

    return checked


def _read_run_outputs(cache_file: Path) -> dict:
    with np.load(cache_file, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    out["skipped"], out["notes"] = str(out["skipped"]), str(out["notes"])
    return out
