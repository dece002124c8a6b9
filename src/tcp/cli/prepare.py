"""``tcp prepare``: fill the feature cache ``tcp train`` reads, fitting nothing (optionally in N parallel jobs)."""

from __future__ import annotations

from tcp.cli.hydra_app import _override_key, hydra_command, split_hydra_argv
from tcp.cli.hydra_place import hydra_place
from tcp.core.errors import ConfigError

# what `tcp prepare` adds to the user's command line: its options' node, and its own output folders (a job
# writes prepare.json and Hydra's .hydra/ there, beside no experiment's) where the user does not choose them ...
PREPARE_DEFAULTS = (
    "hydra.run.dir=outputs/prepare/${now:%Y-%m-%d_%H-%M-%S}",
    "hydra.sweep.dir=outputs/prepare/multirun/${now:%Y-%m-%d_%H-%M-%S}",
)
# ... and always: no MLflow run (no model, no metric; no sweep parent either)
PREPARE_ALWAYS = ("+prepare=default", "tracking.enabled=false")


def prepare_overrides(argv) -> list[str]:
    """The Hydra command line of ``tcp prepare argv``: its flags (``--jobs`` expanded, :func:`expand_jobs`),
    its overrides, then :data:`PREPARE_DEFAULTS` of the keys they do not set, then :data:`PREPARE_ALWAYS`."""
    flags, overrides = split_hydra_argv(expand_jobs(argv))
    keys = {_override_key(a) for a in overrides}
    return [*flags, *overrides, *(a for a in PREPARE_DEFAULTS if _override_key(a) not in keys), *PREPARE_ALWAYS]


def prepare(argv):
    """``tcp prepare``: the Hydra app of :func:`tcp.experiment.prepare`, composed as ``tcp train``'s (the same
    ``data=...``, stage options and feature-cache key), with ``--jobs N`` (:func:`expand_jobs`)."""

    def _prepare(cfg):
        # deferred: the stages and the data pipeline, for `tcp prepare` only
        from tcp.experiment import prepare as prepare_task
        from tcp.core.parallel import size_threads_to_allocation

        size_threads_to_allocation()  # a scheduler's job (SLURM, submitit_local): threads = its allocated CPUs
        return prepare_task(cfg, hydra_place())  # where the job runs, read from Hydra here, once

    return hydra_command("tcp prepare", _prepare, prepare_overrides(argv))


def expand_jobs(argv) -> list[str]:
    """``tcp prepare``'s ``--jobs N`` (or ``--jobs=N``) as Hydra's command line: a multirun of N jobs, job i
    filling the cache for share i of N (``-m prepare.shards=N prepare.shard=range(N)``), launched by joblib
    with N workers (``hydra/launcher=joblib hydra.launcher.n_jobs=N``) unless ``argv`` names a launcher
    (``hydra/launcher=submitit_slurm``: its own settings apply). Without ``--jobs``, ``argv`` unchanged.

    Raises
    ------
    ConfigError
        ``--jobs`` without an integer >= 1, or beside ``prepare.shard`` / ``prepare.shards`` (it sets them).
    """
    rest, jobs = [], None
    args = list(argv)
    while args:
        a = args.pop(0)
        if a == "--jobs" or a.startswith("--jobs="):
            value = a.split("=", 1)[1] if "=" in a else (args.pop(0) if args else "")
            if not (value.isascii() and value.isdigit() and int(value) >= 1):
                raise ConfigError(f"--jobs={value!r}: expected an integer >= 1 (the number of parallel jobs)")
            jobs = int(value)
        else:
            rest.append(a)
    if jobs is None:
        return rest
    clash = [a for a in rest if _override_key(a) in ("prepare.shard", "prepare.shards")]
    if clash:
        raise ConfigError(f"--jobs {jobs} sets prepare.shard and prepare.shards: give either --jobs or {clash[0]!r}")
    added = [f"prepare.shards={jobs}", f"prepare.shard=range({jobs})"]
    launcher = [a.split("=", 1)[1] for a in rest if _override_key(a) == "hydra/launcher" and "=" in a]
    if not launcher:
        added.append("hydra/launcher=joblib")
    if (launcher or ["joblib"])[-1] == "joblib" and not any(a.startswith("hydra.launcher.n_jobs=") for a in rest):
        added.append(f"hydra.launcher.n_jobs={jobs}")
    return ["-m", *(a for a in rest if a not in ("-m", "--multirun")), *added]
