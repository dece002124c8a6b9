"""``tcp train`` with a timer around each phase: run by ``bench_cold.py --phases`` in place of the ``tcp`` script.

    python benchmarks/cold_phases.py OUT.json [overrides...]

Runs ``tcp train [overrides...]`` in this process, as the ``tcp`` console script does, with each phase's function
wrapped in a timer (wall time, this process's CPU time, and the CPU time of the worker processes it waited for),
and writes them to ``OUT.json`` at exit: ``{"phases": [{"label", "depth", "calls", "wall", "cpu", "child_cpu"}],
"total": {...}}``. A phase whose function the checkout does not have (an older commit) is left out, so one
driver times any checkout that ``PYTHONPATH`` points at.
"""

from __future__ import annotations

import atexit
import json
import resource
import sys
import time

T0 = time.perf_counter()

# (label, depth, module, attribute): depth is the nesting shown in the table; a phase inside another is
# part of its time, not added to it
PHASES = [
    ("settings (config checked)", 0, "tcp.experiment", "settings"),
    ("MLflow run start (store, database)", 0, "tcp.reporting.tracking.job", "JobRun.__enter__"),
    ("load (stages, run logs)", 0, "tcp.experiment", "load"),
    ("features (frames, samples)", 0, "tcp.experiment", "features"),
    ("cross-validation (GP fits)", 0, "tcp.experiment", "cross_validate"),
    ("truth-reference GP", 1, "tcp.experiment.fit", "reference_prediction"),
    ("final fit", 0, "tcp.experiment", "final_fit"),
    ("evaluate (metrics, bootstrap)", 0, "tcp.experiment", "evaluate"),
    ("record (files, MLflow)", 0, "tcp.experiment", "record"),
    ("data figures", 1, "tcp.experiment.outputs", "write_data_figures"),
    ("result figures", 1, "tcp.experiment.outputs", "figures"),
    ("MLflow logging", 1, "tcp.experiment.outputs", "log_run"),
    ("pyfunc model", 2, "tcp.reporting.tracking.job", "JobRun.log_pyfunc_model"),
    ("MLflow run end", 0, "tcp.reporting.tracking.job", "JobRun.__exit__"),
]

TIMES: dict[str, dict] = {}


def cpu_times() -> tuple[float, float]:
    """(this process's CPU seconds, its waited-for children's)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, kids.ru_utime + kids.ru_stime


def add(label: str, depth: int, wall: float, cpu: float, child_cpu: float) -> None:
    t = TIMES.setdefault(label, {"label": label, "depth": depth, "calls": 0, "wall": 0.0, "cpu": 0.0, "child_cpu": 0.0})
    t["calls"] += 1
    t["wall"] += wall
    t["cpu"] += cpu
    t["child_cpu"] += child_cpu


def timed(label: str, depth: int, fn):
    def wrapper(*args, **kwargs):
        t, (c, k) = time.perf_counter(), cpu_times()
        try:
            return fn(*args, **kwargs)
        finally:
            c1, k1 = cpu_times()
            add(label, depth, time.perf_counter() - t, c1 - c, k1 - k)

    return wrapper


def wrap_phases() -> None:
    """Wrap every phase the checkout has (a module attribute, or ``Class.method``)."""
    import importlib

    for label, depth, module, attr in PHASES:
        try:
            owner = importlib.import_module(module)
        except ImportError:
            continue
        *path, name = attr.split(".")
        for part in path:
            owner = getattr(owner, part, None)
        if owner is not None and callable(getattr(owner, name, None)):
            setattr(owner, name, timed(label, depth, getattr(owner, name)))


def write(out: str) -> None:
    cpu, child_cpu = cpu_times()
    total = {"wall": time.perf_counter() - T0, "cpu": cpu, "child_cpu": child_cpu}
    order = [label for label, *_ in PHASES]
    phases = sorted(TIMES.values(), key=lambda t: order.index(t["label"]) if t["label"] in order else -1)
    with open(out, "w") as f:
        json.dump({"phases": phases, "total": total}, f, indent=1)


def main() -> int:
    out, overrides = sys.argv[1], sys.argv[2:]
    t, (c, k) = time.perf_counter(), cpu_times()
    from tcp.cli import main as tcp_main  # what the console script imports

    import tcp.experiment  # noqa: F401  (torch, GPyTorch: `tcp train` imports them before its first phase)

    c1, k1 = cpu_times()
    add("imports (tcp, torch, GPyTorch)", 0, time.perf_counter() - t, c1 - c, k1 - k)
    wrap_phases()
    atexit.register(write, out)
    return tcp_main(["train", *overrides])


if __name__ == "__main__":  # the frame workers (spawned) import this module as __mp_main__: they must not train
    sys.exit(main())
