"""Cold commands, timed end to end: ``tcp train`` on the default data with empty caches (issue 28).

    .venv/bin/python benchmarks/bench_cold.py [--repeats 3] [--baseline PATH] [--phases] [--sim-cache DIR]
                                              [--work DIR] [--keep] [--simulate] [-- overrides...]

Each row is a command a user runs on a cold machine, described by a few functions (:class:`Row`): ``prepare``
makes a fresh place for one repeat, ``command`` is what runs there (timed: its whole wall time, start-up and
exit included), ``collect`` reads what it left (digests of its results, to check that every repeat and every
checkout computed the same). Rows: ``cold-train``, ``tcp train`` (``make run``) with an empty feature, fit,
figure and digest cache (``$TCP_CACHE_DIR`` a fresh folder whose ``sim`` links to ``--sim-cache``, so the
simulated default data set is reused, never simulated again) in a fresh working folder (its MLflow database
created by the run, as on a fresh checkout).

``--baseline PATH``: a checkout of another commit (``git worktree add PATH <commit>``), run in the same
benchmark with ``PYTHONPATH`` pointing at its ``src`` (and its plugins'), repeats interleaved with this
checkout's; the table gives each one's median and the ratio baseline / this. Both run on this interpreter
(``.venv``) and its installed packages. ``--phases``: run ``cold_phases.py`` instead of the ``tcp`` script, which
times each phase of the experiment inside the process, and print the per-phase medians too.

The data must be there for each checkout (its simulator's cache key: a checkout with other simulator code has
another entry); ``--simulate`` simulates a missing entry first, untimed. The machine may be shared: the load
average is printed before and after; the CPU times (``--phases``) are the steadier figures there.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sqlite3
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from common import cpu_name, tcp_exe

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent


# -- checkouts --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Checkout:
    """A source tree whose ``tcp`` is run: this one, or ``--baseline``."""

    label: str
    root: Path

    def env(self, cache: Path) -> dict:
        """The environment of a command of this checkout with the cache root ``cache``."""
        src = [self.root / "src", self.root / "plugins" / "lbp" / "src", self.root / "plugins" / "cnn" / "src"]
        env = dict(os.environ, TCP_CACHE_DIR=str(cache), PYTHONPATH=os.pathsep.join(str(p) for p in src))
        env.pop("TCP_CONF_DIR", None)  # each checkout composes its own conf/
        return env


def python_of(checkout: Checkout, code: str, cache: Path) -> str:
    """Stdout of ``python -c code`` with ``checkout``'s code; exits naming the checkout on failure."""
    proc = subprocess.run(
        [sys.executable, "-c", code], env=checkout.env(cache), capture_output=True, text=True, cwd=checkout.root
    )
    if proc.returncode != 0:
        raise SystemExit(f"{checkout.label} ({checkout.root}): python -c failed:\n{proc.stderr[-2000:]}")
    return proc.stdout.strip()


# -- the cold-train row ------------------------------------------------------------------------------------------
SIM_KEY = (
    "from tcp.sim.source import sim_cache_key, sim_config; "
    "print(sim_cache_key(sim_config({'preset': 'default', 'sim': {}})))"
)
SIMULATE = (
    "from tcp.sim.source import simulated_runs, sim_config; "
    "print(len(simulated_runs(sim_config({'preset': 'default', 'sim': {}}))))"
)


def fresh_cache(place: Path, sim_cache: Path) -> Path:
    """``place/cache``: an empty cache root whose ``sim`` is ``sim_cache``."""
    cache = place / "cache"
    cache.mkdir(parents=True)
    (cache / "sim").symlink_to(sim_cache.resolve(), target_is_directory=True)
    return cache


def check_data(checkout: Checkout, args) -> None:
    """Exit (or, with ``--simulate``, simulate untimed) unless the default data set of ``checkout``'s simulator is in
    ``--sim-cache``. With data overrides the entry is the user's to provide."""
    if any(o.lstrip("+").startswith("data") for o in args.overrides):
        return
    scratch = args.work / f"check-{checkout.label}"
    shutil.rmtree(scratch, ignore_errors=True)
    cache = fresh_cache(scratch, args.sim_cache)
    key = python_of(checkout, SIM_KEY, cache)
    if not (args.sim_cache / key / "COMPLETE").is_file():
        if not args.simulate:
            raise SystemExit(
                f"{checkout.label}: no default data set of its simulator (key {key}) in {args.sim_cache}; "
                "run `tcp train` once with that checkout, or pass --simulate"
            )
        t = time.perf_counter()
        python_of(checkout, SIMULATE, cache)
        print(f"{checkout.label}: simulated the default data set ({key}) in {time.perf_counter() - t:.0f} s, untimed")
    shutil.rmtree(scratch, ignore_errors=True)


def cold_train_prepare(checkout: Checkout, place: Path, args) -> dict:
    cwd = place / "cwd"
    cwd.mkdir(parents=True)
    return {"cwd": cwd, "env": checkout.env(fresh_cache(place, args.sim_cache)), "phases": place / "phases.json"}


def cold_train_command(checkout: Checkout, ctx: dict, args) -> list[str]:
    if args.phases:
        return [sys.executable, str(HERE / "cold_phases.py"), str(ctx["phases"]), *args.overrides]
    return [sys.executable, tcp_exe(), "train", *args.overrides]


def mlflow_keys(db: Path) -> dict:
    """The sorted param, metric and tag keys of the runs in an MLflow SQLite store."""
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        return {
            t: sorted({k for (k,) in con.execute(f"SELECT DISTINCT key FROM {t}")})
            for t in ("params", "metrics", "tags")
        }


def cold_train_collect(ctx: dict) -> dict:
    """Digests of the run's ``tables.txt`` and ``predictions.csv``, a digest of its MLflow key sets, and its phases."""
    (run,) = (ctx["cwd"] / "outputs" / "runs").iterdir()
    out = {f: hashlib.sha256((run / f).read_bytes()).hexdigest()[:16] for f in ("tables.txt", "predictions.csv")}
    keys = json.dumps(mlflow_keys(ctx["cwd"] / "outputs" / "mlflow.db"), sort_keys=True)
    out["MLflow keys"] = hashlib.sha256(keys.encode()).hexdigest()[:16]
    if ctx["phases"].is_file():
        out["phases"] = json.loads(ctx["phases"].read_text())
    return out


# -- rows -------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Row:
    """One timed command: a fresh place for a repeat (``prepare`` -> ``{"cwd", "env", ...}``), the command run there,
    and what it left (``collect`` -> digests that every repeat and checkout must share, and optional ``phases``).
    ``check``: run once per checkout before any timing (data present, ...)."""

    name: str
    prepare: Callable[[Checkout, Path, argparse.Namespace], dict]
    command: Callable[[Checkout, dict, argparse.Namespace], list[str]]
    collect: Callable[[dict], dict]
    check: Callable[[Checkout, argparse.Namespace], None] = lambda checkout, args: None


ROWS = {
    "cold-train": Row(
        "cold tcp train, default data, empty caches",
        cold_train_prepare,
        cold_train_command,
        cold_train_collect,
        check_data,
    ),
}


def run_once(row: Row, checkout: Checkout, place: Path, args) -> tuple[float, dict]:
    """Wall time of one repeat of ``row`` for ``checkout`` in ``place``, and what it left."""
    ctx = row.prepare(checkout, place, args)
    cmd = row.command(checkout, ctx, args)
    t = time.perf_counter()
    proc = subprocess.run(
        cmd, cwd=ctx["cwd"], env=ctx["env"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        sys.stdout.write(proc.stdout[-4000:])
        raise SystemExit(f"{row.name}, {checkout.label}: {' '.join(cmd)} failed with exit code {proc.returncode}")
    return wall, row.collect(ctx)


# -- tables -----------------------------------------------------------------------------------------------------
def print_times(rows, checkouts, walls) -> None:
    print(f"\n{'row':<44} {'checkout':<10} {'median':>9} {'min':>9}  walls (s)")
    for name in rows:
        for c in checkouts:
            w = walls[name, c.label]
            print(
                f"{ROWS[name].name:<44} {c.label:<10} {statistics.median(w):>7.1f} s {min(w):>7.1f} s  "
                f"{', '.join(f'{x:.1f}' for x in w)}"
            )
        if len(checkouts) == 2:
            ratio = statistics.median(walls[name, checkouts[1].label]) / statistics.median(
                walls[name, checkouts[0].label]
            )
            print(f"{'':<44} {'ratio':<10} {ratio:>7.2f} x   (baseline / this checkout, medians)")


def print_checks(rows, checkouts, left) -> None:
    """Whether every repeat of every checkout left the same results (digests), row by row."""
    for name in rows:
        seen = {}
        for c in checkouts:
            for d in left[name, c.label]:
                for k, v in d.items():
                    if k != "phases":
                        seen.setdefault(k, set()).add(v)
        for k, vs in seen.items():
            verdict = "identical" if len(vs) == 1 else f"DIFFERENT ({len(vs)} versions: {', '.join(sorted(vs))})"
            print(f"{ROWS[name].name}: {k} {verdict} across every repeat and checkout")


def phase_medians(results: list[dict]) -> dict:
    """label -> (depth, median wall, median cpu, median child cpu) over the repeats' phases, with the total."""
    out = {}
    for label in dict.fromkeys(p["label"] for r in results for p in r["phases"]["phases"]):
        ps = [p for r in results for p in r["phases"]["phases"] if p["label"] == label]
        out[label] = (ps[0]["depth"], *(statistics.median(p[k] for p in ps) for k in ("wall", "cpu", "child_cpu")))
    totals = [r["phases"]["total"] for r in results]
    out["total in the process"] = (0, *(statistics.median(t[k] for t in totals) for k in ("wall", "cpu", "child_cpu")))
    return out


def print_phases(rows, checkouts, left) -> None:
    for name in rows:
        meds = {c.label: phase_medians(left[name, c.label]) for c in checkouts if left[name, c.label][0].get("phases")}
        if not meds:
            continue
        labels = list(dict.fromkeys(label for m in meds.values() for label in m))
        head = "".join(f"{c + ' wall':>14}{'cpu':>8}{'workers':>9}" for c in meds)
        print(f"\n{ROWS[name].name}, per phase (medians, s; cpu: this process, workers: its frame workers')")
        print(f"{'phase':<44}{head}")
        for label in labels:
            depth = next(m[label][0] for m in meds.values() if label in m)
            cells = "".join(
                f"{m[label][1]:>14.2f}{m[label][2]:>8.2f}{m[label][3]:>9.2f}"
                if label in m
                else f"{'-':>14}{'':>8}{'':>9}"
                for m in meds.values()
            )
            print(f"{'  ' * depth + label:<44}{cells}")


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def parse(argv) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="repeats per row and checkout (default 3)")
    ap.add_argument("--rows", nargs="+", default=list(ROWS), choices=list(ROWS), help="rows to run (default all)")
    ap.add_argument("--baseline", type=Path, default=None, help="a checkout of another commit, run beside this one")
    ap.add_argument("--phases", action="store_true", help="time each phase inside the process too")
    default_sim = Path(os.environ.get("TCP_CACHE_DIR") or Path.home() / ".cache" / "tcp") / "sim"
    ap.add_argument("--sim-cache", type=Path, default=default_sim, help=f"the simulator cache to reuse ({default_sim})")
    ap.add_argument("--work", type=Path, default=ROOT / "outputs" / "bench_cold", help="scratch folder")
    ap.add_argument("--keep", action="store_true", help="keep each repeat's folder (cache, outputs)")
    ap.add_argument("--simulate", action="store_true", help="simulate a checkout's missing default data set first")
    ap.add_argument("overrides", nargs="*", help="tcp train overrides, after --")
    args = ap.parse_args(argv)
    args.work = args.work.resolve()
    return args


def main(argv=None) -> int:
    args = parse(argv)
    checkouts = [Checkout("this", ROOT)]
    if args.baseline is not None:
        checkouts.append(Checkout("baseline", args.baseline.resolve()))
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores; load average before: {load()}")
    for name in args.rows:
        for c in checkouts:
            ROWS[name].check(c, args)
    walls = {(n, c.label): [] for n in args.rows for c in checkouts}
    left = {(n, c.label): [] for n in args.rows for c in checkouts}
    for r in range(args.repeats):
        for name in args.rows:
            for c in checkouts if r % 2 == 0 else checkouts[::-1]:  # alternate who goes first
                place = args.work / f"{name}-{c.label}-{r}"
                shutil.rmtree(place, ignore_errors=True)
                wall, got = run_once(ROWS[name], c, place, args)
                walls[name, c.label].append(wall)
                left[name, c.label].append(got)
                print(f"  repeat {r + 1}, {name}, {c.label}: {wall:.1f} s", flush=True)
                if not args.keep:
                    shutil.rmtree(place, ignore_errors=True)
    print(f"\n{cpu_name()}, {os.cpu_count()} cores; {args.repeats} repeats; load average after: {load()}")
    for c in checkouts:
        print(f"  {c.label}: {c.root}")
    print_times(args.rows, checkouts, walls)
    print_checks(args.rows, checkouts, left)
    if args.phases:
        print_phases(args.rows, checkouts, left)
    return 0


if __name__ == "__main__":
    sys.exit(main())
