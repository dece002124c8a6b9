"""``tcp prepare``'s job: the per-run feature cache that ``tcp train`` with the same config reads, filled for
one share of the run logs (:func:`prepare_cache`), fitting nothing; and its summary (:func:`prepare_summary`,
:func:`prepare_line`)."""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tcp.core.io import write_text_atomic
from tcp.core.jobplace import JobPlace
from tcp.data.featurecache import PreparedRun, feature_cache_dir, prepare_runs, shard_runs
from tcp.data.sources import resolve_runs
from tcp.experiment.config import Settings, stages_of


def prepare_cache(s: Settings, place: JobPlace) -> dict[str, Any]:
    """Fill the feature cache for the settings' share of the run logs (``prepare.shard`` of ``prepare.shards``);
    print one line (:func:`prepare_line`) and write the summary, with every run's entry, to ``prepare.json`` in
    the job's output folder (``place``).

    The run logs come from the data source as in training (a simulated data set is simulated once, under its
    lock, by the first job that needs it, while the others wait); runs ``shard::shards`` of them sorted
    (:func:`tcp.data.featurecache.shard_runs`) get their entries from :func:`tcp.data.featurecache.prepare_runs`,
    with the stages, configs and key of :func:`tcp.data.dataset.build_samples` in training.

    Returns
    -------
    dict
        :func:`prepare_summary`.
    """
    shard, shards = s.shard
    t0 = time.perf_counter()
    stages = stages_of(s)
    run_paths = resolve_runs(s.data, s.robot, progress=s.progress)
    mine = shard_runs(run_paths, shard, shards)
    done = prepare_runs(mine, stages, s.stage_nodes, s.pairing, workers=s.workers, progress=s.progress)
    summary = prepare_summary(
        done,
        shard,
        shards,
        len(run_paths),
        time.perf_counter() - t0,
        feature_cache_dir(stages, s.stage_nodes, s.pairing),
    )
    print(prepare_line(summary), flush=True)
    out = place.output()
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "prepare.json", json.dumps(summary, indent=1) + "\n")
    return summary


def prepare_summary(
    done: Sequence[PreparedRun], shard: int, shards: int, n_runs: int, seconds: float, cache_dir: str | Path
) -> dict[str, Any]:
    """One ``tcp prepare`` job in numbers.

    Parameters
    ----------
    done : list of tcp.data.featurecache.PreparedRun
        The job's runs.
    shard, shards : int
        Its share.
    n_runs : int
        Runs of the whole data set; those not in ``done`` were skipped (other shares).
    seconds : float
        Wall time of the job (data source, fingerprints, stages).
    cache_dir : path
        The entries' folder (``<cache>/features/<key>``).

    Returns
    -------
    dict
        ``shard``, ``shards``, ``runs`` (the data set's), ``built`` / ``cached`` (``{"runs", "frames"}``),
        ``skipped`` (``{"runs"}``: in other shares), ``seconds``, ``built_frames_per_s`` (frames built per
        second of the job; 0 when none was built), ``cache_dir``, ``entries`` (one mapping per run).
    """
    count = {
        s: {"runs": sum(1 for r in done if r.status == s), "frames": sum(r.frames for r in done if r.status == s)}
        for s in ("built", "cached")
    }
    return {
        "shard": shard,
        "shards": shards,
        "runs": n_runs,
        **count,
        "skipped": {"runs": n_runs - len(done)},
        "seconds": seconds,
        "built_frames_per_s": count["built"]["frames"] / seconds if seconds > 0 else 0.0,
        "cache_dir": str(cache_dir),
        "entries": [dataclasses.asdict(r) for r in done],
    }


def prepare_line(summary: dict[str, Any]) -> str:
    """:func:`prepare_summary` in one line: ``tcp prepare: shard 0/2: built 2 runs (48 frames), already cached
    0 runs (0 frames), skipped 1 run (other shards); 13.2 s, 3.6 frames/s built; cache <folder>``."""

    def runs(n: int) -> str:
        return f"{n} run" + ("" if n == 1 else "s")

    b, c = summary["built"], summary["cached"]
    return (
        f"tcp prepare: shard {summary['shard']}/{summary['shards']}: "
        f"built {runs(b['runs'])} ({b['frames']} frames), "
        f"already cached {runs(c['runs'])} ({c['frames']} frames), "
        f"skipped {runs(summary['skipped']['runs'])} (other shards); "
        f"{summary['seconds']:.1f} s, {summary['built_frames_per_s']:.1f} frames/s built; "
        f"cache {summary['cache_dir']}"
    )
