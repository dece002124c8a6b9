"""``tcp compare``: compare the child runs of one sweep (or all runs of an experiment) in MLflow.

Prints, writes to ``--out`` (default ``outputs/compare/<id>``) and -- when given a parent run --
logs under the parent's ``compare/`` artifact folder:

* thesis Table 4.1 across CD gates (training / prediction samples per TNUD class, gates as columns),
* thesis Table 4.3 across CD gates (test RMSE: TNUD uniform, non-uniform, all; no TNUD; the baselines,
  the truth-feature reference and the noise floor where the runs logged them), each cell ``0.454 [0.431,
  0.478]`` where the run logged the interval, the plain value otherwise (runs of an older tcp),
* the paired difference TNUD - no TNUD per gate and a calibration table (95 % coverage, NLPD) per gate,
* the **selection on validation** in each (descriptor, kernel) group -- and across all runs, per descriptor,
  when the runs differ in those: for each outer fold the setting with the lowest inner-validation objective
  (``fold.val.tnud.all.rmse``; ``fold.val.pooled.all.rmse`` for ``tnud=none``), never the test rows. What is
  reported for a selection is its outer-fold result: each outer fold's rows from the run picked for that
  fold (its ``predictions.csv``), scored with the block bootstrap of the runs' ``intervals`` settings, with
  the paired difference against the pooled GP on the same rows,
* a descriptor x kernel table of those selections, when the runs differ in them,
* TNUD precision / recall against the simulator's ground truth per CD gate,
* ``rmse_vs_cd_gate.png`` (thesis Fig. 4.4), ``prediction_vs_truth_picked.png`` (Fig. 4.5/4.6 of the run
  picked on validation in most outer folds) and ``texture_pca_<descriptor>.png`` (Fig. 4.3, the run picked
  for each descriptor), plus ``compare.txt`` and ``runs.csv``.

Without validation metrics (children trained without ``split.validation_folds``) nothing is picked: the
tables are printed and the text says how to get a pick; a figure that needs a pick is left out. Children that
do not share their outer folds (tag ``split.folds_digest``) are not picked from either. A group of one run
needs no pick.

Every cell is labelled exploratory except the one primary comparison: TNUD-gated (at the CD gate picked on
validation) against no TNUD, all samples, RMSE, with ``split=blocked`` (param ``split.kind``).

Usage::

    tcp compare <parent run id | experiment name> [--tracking-uri U] [--out DIR]
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tempfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from tcp.core import contracts
from tcp.core.errors import TcpError
from tcp.core.io import atomic_path, safe_name
from tcp.model.evaluation import ci_names
from tcp.model.intervals import BlockBootstrap
from tcp.reporting import report
from tcp.core.uri import resolve_uri, sqlite_path

PARENT_TAG = "mlflow.parentRunId"
DIGEST_TAG = "split.folds_digest"
_DETECTION = re.compile(r"^detection\.cd(?P<gate>[0-9.]+)\.(?P<what>precision|recall)$")
_PROGRESS_ENV = "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"
INTERVAL_DEFAULTS = contracts.INTERVAL_DEFAULTS.as_dict()  # for runs that did not log their intervals
HOW_TO_PICK = ("train the sweep with split.validation_folds=3 (inner folds inside each outer training set) "
               "to get a pick")


class CompareError(TcpError, ValueError):
    """A comparison that cannot be made: unknown run or experiment, no child runs."""


class NoPick(CompareError):
    """A selection that cannot be made honestly (no validation metrics, different outer folds); the tables
    are still printed, with this message in place of the pick."""


@dataclass
class RunRow:
    """What the comparison needs from one child run."""

    run_id: str
    name: str
    cd_gate: float | None
    tnud_enabled: bool
    descriptor: str
    kernel: str
    metrics: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    tags: dict = field(default_factory=dict)

    def m(self, key: str) -> float:
        v = self.metrics.get(key)
        return float("nan") if v is None else float(v)

    @property
    def objective(self) -> str:
        """The run's objective: the TNUD all-sample RMSE when TNUD is on, else the pooled GP's."""
        return contracts.objective_key(self.tnud_enabled)

    @property
    def validation_key(self) -> str:
        """The per-outer-fold history a setting is picked on: ``fold.val.<objective>``."""
        return f"fold.val.{self.objective}"

    @property
    def folds_digest(self) -> str | None:
        return self.tags.get(DIGEST_TAG) or None

    @property
    def split_kind(self) -> str | None:
        return self.params.get("split.kind")

    def interval_args(self) -> dict:
        """The run's ``intervals`` settings (block_length, replicates, seed, level), defaults for old runs."""
        out = dict(INTERVAL_DEFAULTS)
        for k, cast in (("block_length", float), ("replicates", int), ("seed", int), ("level", float)):
            v = self.params.get(f"intervals.{k}")
            try:
                out[k] = cast(float(v)) if cast is int else cast(v)
            except (TypeError, ValueError):
                pass
        return out


# --------------------------------------------------------------------------------------------------
# loading


def _short(target: str | None) -> str:
    return "" if not target else str(target).rsplit(".", 1)[-1]


def _as_bool(text, default=True) -> bool:
    if text is None:
        return default
    return str(text).strip().lower() in ("true", "1", "yes", "on")


def _as_float(text) -> float | None:
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def run_row(run) -> RunRow:
    """A :class:`RunRow` from an ``mlflow.entities.Run``."""
    p, t = run.data.params, run.data.tags
    return RunRow(
        run_id=run.info.run_id,
        name=run.info.run_name or run.info.run_id[:8],
        cd_gate=_as_float(p.get("tnud.cd_gate")),
        tnud_enabled=_as_bool(p.get("tnud.enabled"), default=True),
        descriptor=t.get("stage.descriptor") or _short(p.get("descriptor._target_")),
        kernel=t.get("stage.kernel") or _short(p.get("regressor.kernel._target_")),
        metrics=dict(run.data.metrics),
        params=dict(p),
        tags=dict(t),
    )


def _client(tracking_uri: str | None):
    from mlflow.tracking import MlflowClient

    uri = tracking_uri or resolve_uri(None)
    db = sqlite_path(uri)
    if db is not None and not db.exists():
        raise CompareError(f"no tracking store at {db} (tracking URI {uri}); pass --tracking-uri")
    return MlflowClient(tracking_uri=uri), uri


def _search_all(client, experiment_ids, filter_string=""):
    runs, token = [], None
    while True:
        page = client.search_runs(experiment_ids, filter_string=filter_string, max_results=1000, page_token=token)
        runs.extend(page)
        token = page.token
        if not token:
            return runs


def load_runs(client, target: str):
    """Find the runs to compare.

    Returns
    -------
    (parent, rows, label)
        ``parent`` is the parent ``Run`` (None for an experiment name), ``rows`` the child runs as
        :class:`RunRow` sorted by (descriptor, kernel, CD gate), ``label`` a name for the output folder.

    Raises
    ------
    CompareError
        Unknown run id / experiment name (the message lists the experiments), or no child runs.
    """
    from mlflow.exceptions import MlflowException

    parent = None
    if contracts.is_run_id(target):
        try:
            parent = client.get_run(target)
        except MlflowException:
            parent = None
    if parent is not None:
        runs = _search_all(client, [parent.info.experiment_id], f"tags.`{PARENT_TAG}` = '{target}'")
        if not runs:
            raise CompareError(f"run {target} has no child runs (tag {PARENT_TAG}); is it a sweep's parent run?")
        label = target
    else:
        exp = client.get_experiment_by_name(target)
        if exp is None:
            names = sorted(e.name for e in client.search_experiments())
            raise CompareError(
                f"{target!r} is neither a run id nor an experiment name in this store; "
                f"experiments: {', '.join(names) if names else '(none)'}"
            )
        runs = _search_all(client, [exp.experiment_id])
        parents = {r.data.tags.get(PARENT_TAG) for r in runs}
        runs = [r for r in runs if r.info.run_id not in parents]
        if not runs:
            raise CompareError(f"experiment {target!r} has no runs")
        label = safe_name(target)
    rows = [run_row(r) for r in runs]
    rows.sort(key=lambda r: (r.descriptor, r.kernel, r.cd_gate if r.cd_gate is not None else -1.0, r.name))
    return parent, rows, label


def validation_histories(client, rows: list[RunRow]) -> dict[str, dict[int, float]]:
    """Run id -> {outer fold step: inner-validation objective} (``fold.val.<objective>``) of each run that
    logged its validation summary (``val.<objective>``); ``{}`` for a run without."""
    out = {}
    for r in rows:
        if f"val.{r.objective}" not in r.metrics:
            out[r.run_id] = {}
            continue
        out[r.run_id] = {int(m.step): float(m.value) for m in client.get_metric_history(r.run_id, r.validation_key)}
    return out


def _download(client, run_id: str, artifact: str, folder: str) -> str | None:
    """``artifact`` of a run downloaded into ``folder`` (no progress bar); None when the run has none."""
    old = os.environ.get(_PROGRESS_ENV)
    os.environ[_PROGRESS_ENV] = "false"  # no download progress bar on stderr
    try:
        return client.download_artifacts(run_id, artifact, folder)
    except Exception:
        return None
    finally:
        if old is None:
            os.environ.pop(_PROGRESS_ENV, None)
        else:
            os.environ[_PROGRESS_ENV] = old


class Predictions:
    """The ``predictions.csv`` artifact of each run, downloaded once (a ``DataFrame``, or None)."""

    def __init__(self, client):
        self.client = client
        self._frames: dict = {}

    def __getitem__(self, run_id: str):
        import pandas as pd

        if run_id not in self._frames:
            with tempfile.TemporaryDirectory() as tmp:
                local = _download(self.client, run_id, "predictions.csv", tmp)
                self._frames[run_id] = None if local is None else pd.read_csv(local)
        return self._frames[run_id]


# --------------------------------------------------------------------------------------------------
# selection on validation


@dataclass
class Selection:
    """A setting picked per outer fold on the inner-validation objective, and what that pick scored.

    Attributes
    ----------
    scope : str
        What was chosen among, in words (``SFTA / RbfKernel``, ``all runs``).
    candidates : list of RunRow
        In the order ties are broken (the first wins).
    steps : list of int
        The outer fold steps (``repeat * k + fold``).
    val : dict
        step -> run id -> validation objective (NaN where a run logged none for that step).
    picks : dict
        step -> the run picked for that outer fold; empty for a lone candidate (nothing to choose).
    result : dict or None
        The outer-fold result (:func:`score_outer_folds`), filled in by :func:`compare`.
    """

    scope: str
    candidates: list
    steps: list = field(default_factory=list)
    val: dict = field(default_factory=dict)
    picks: dict = field(default_factory=dict)
    result: dict | None = None

    @property
    def lone(self) -> bool:
        return len(self.candidates) == 1

    def pick_counts(self) -> Counter:
        return Counter(r.run_id for r in self.picks.values())

    def most_picked(self) -> RunRow:
        """The run picked in most outer folds (ties: the earlier candidate); the lone candidate if alone."""
        if self.lone:
            return self.candidates[0]
        counts = self.pick_counts()
        return max(self.candidates, key=lambda r: (counts.get(r.run_id, 0), -self.candidates.index(r)))


def check_shared_folds(candidates: list[RunRow]) -> str:
    """The outer folds' digest every candidate shares (tag ``split.folds_digest``).

    Raises
    ------
    NoPick
        When a candidate has no digest or two digests differ; the message names the runs of each digest.
    """
    by_digest: dict = {}
    for r in candidates:
        by_digest.setdefault(r.folds_digest, []).append(r)
    if len(by_digest) == 1 and None not in by_digest:
        return next(iter(by_digest))
    parts = [f"{'no digest' if d is None else d}: {', '.join(f'{r.name} ({r.run_id})' for r in rs)}"
             for d, rs in by_digest.items()]
    raise NoPick(f"the runs do not share their outer folds (tag {DIGEST_TAG}), so their validation scores are "
                 f"not comparable; {'; '.join(parts)}. Train every job of the sweep with the same data, split and seed")


def select_on_validation(candidates: list[RunRow], histories: dict[str, dict[int, float]], scope: str = "") -> Selection:
    """Pick, for each outer fold step j, the candidate with the lowest inner-validation objective at j.

    Only the validation histories are read (``fold.val.<objective>`` per outer fold, computed on inner
    folds of that fold's training rows): no test value enters the choice.

    Parameters
    ----------
    candidates : list of RunRow
        The settings to choose among; ties go to the earlier one. A single candidate is returned as a
        lone :class:`Selection` without picks (there is nothing to choose, so no validation is needed).
    histories : dict
        Run id -> {step: validation objective} (:func:`validation_histories`).
    scope : str
        A name for the report.

    Raises
    ------
    NoPick
        Candidates with different outer folds (:func:`check_shared_folds`), a candidate without validation
        metrics, candidates whose validation steps differ, or a step where no candidate has a finite value.
    """
    if not candidates:
        raise NoPick(f"{scope or 'selection'}: no runs to choose among")
    if len(candidates) == 1:
        return Selection(scope, list(candidates))
    missing = [r for r in candidates if not histories.get(r.run_id)]
    if missing:
        raise NoPick(f"{len(missing)} of {len(candidates)} runs logged no validation metrics ({missing[0].validation_key}): "
                     f"{', '.join(f'{r.name} ({r.run_id})' for r in missing)}; tcp compare never picks on test rows; "
                     + HOW_TO_PICK)
    check_shared_folds(candidates)
    steps = sorted(histories[candidates[0].run_id])
    for r in candidates[1:]:
        if sorted(histories[r.run_id]) != steps:
            raise NoPick(f"runs {candidates[0].name} ({candidates[0].run_id}) and {r.name} ({r.run_id}) logged validation "
                         f"for different outer folds: steps {steps} and {sorted(histories[r.run_id])}")
    val = {j: {r.run_id: histories[r.run_id][j] for r in candidates} for j in steps}
    picks = {}
    for j in steps:
        finite = [(v, i) for i, r in enumerate(candidates) if math.isfinite(v := val[j][r.run_id])]
        if not finite:
            raise NoPick(f"outer fold {j}: no run has a finite validation objective")
        picks[j] = candidates[min(finite)[1]]
    return Selection(scope, list(candidates), steps, val, picks)


def try_select(candidates, histories, scope) -> Selection | NoPick:
    """:func:`select_on_validation`, with the refusal returned instead of raised."""
    try:
        return select_on_validation(candidates, histories, scope)
    except NoPick as e:
        return e


def outer_fold_rows(selection: Selection, predictions):
    """Each outer fold's ``predictions.csv`` rows from the run picked for that fold, concatenated.

    Parameters
    ----------
    selection : Selection
        With picks.
    predictions : mapping
        Run id -> ``DataFrame`` of the run's ``predictions.csv`` (None when it has none).

    Returns
    -------
    DataFrame
        The picked rows, with a column ``picked`` (the run id each row came from).

    Raises
    ------
    CompareError
        A picked run without ``predictions.csv``, without its ``fold`` column, or without a row of the fold.
    """
    import pandas as pd

    parts = []
    for j in selection.steps:
        r = selection.picks[j]
        df = predictions[r.run_id]
        if df is None:
            raise CompareError(f"run {r.name} ({r.run_id}), picked for outer fold {j}, has no predictions.csv artifact")
        for col in contracts.SCORED_COLUMNS:
            if col not in df.columns:
                raise CompareError(f"predictions.csv of run {r.name} ({r.run_id}) has no column {col!r} "
                                   f"(columns: {', '.join(map(str, df.columns))})")
        part = df[df["fold"] == j]
        if part.empty:
            raise CompareError(f"predictions.csv of run {r.name} ({r.run_id}) holds no row of outer fold {j}, "
                               f"for which it was picked")
        parts.append(part.assign(picked=r.run_id))
    return pd.concat(parts, ignore_index=True)


def score_outer_folds(frame, block_length=contracts.INTERVAL_DEFAULTS.block_length,
                      replicates=contracts.INTERVAL_DEFAULTS.replicates, seed=contracts.INTERVAL_DEFAULTS.seed,
                      level=contracts.INTERVAL_DEFAULTS.level) -> dict:
    """The outer-fold result of a selection: RMSE of the picked predictions, of the pooled GP on the same rows
    and their paired difference, each ``(point, lo, hi)`` from one block bootstrap (blocks of ``block_length``
    metres of travelled distance, resampled within each run; :class:`tcp.model.intervals.BlockBootstrap`).

    Parameters
    ----------
    frame : DataFrame
        Rows with ``run``, ``s`` (m), ``y``, ``mean`` (the picked setting's) and ``pooled_mean`` (g).

    Returns
    -------
    dict
        ``rmse``, ``pooled_rmse``, ``diff`` (picked - pooled), ``n`` (rows), ``level``, ``block_length``.
    """
    boot = BlockBootstrap.from_rows(frame["run"].astype(str).to_numpy(), frame["s"].to_numpy(float),
                                    block_length=block_length, replicates=replicates, seed=seed, level=level)
    y, mean, pooled = (frame[c].to_numpy(float) for c in ("y", "mean", "pooled_mean"))
    return {"rmse": boot.rmse(y, mean), "pooled_rmse": boot.rmse(y, pooled), "diff": boot.rmse_difference(y, mean, pooled),
            "n": int(len(frame)), "level": float(level), "block_length": float(block_length)}


# --------------------------------------------------------------------------------------------------
# tables


def _fmt(v, nd=4) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{nd}f}"


def fmt_interval(point, lo=None, hi=None, nd=3) -> str:
    """``0.454 [0.431, 0.478]``; the plain value without a finite interval; ``-`` without a finite value."""
    if point is None or not math.isfinite(point):
        return "-"
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{point:.{nd}f}"
    return f"{point:.{nd}f} [{lo:.{nd}f}, {hi:.{nd}f}]"


def _gate(g) -> str:
    return "-" if g is None else f"{g:g}"


def setting_label(r: RunRow, with_group: bool = False) -> str:
    """A run's setting in a column header: its CD gate (``none`` for tnud=none), with descriptor/kernel."""
    gate = _gate(r.cd_gate) if r.tnud_enabled else "none"
    return f"{r.descriptor or '?'}/{r.kernel or '?'}@{gate}" if with_group else gate


def groups(rows: list[RunRow]) -> dict[tuple[str, str], list[RunRow]]:
    """Rows grouped by (descriptor, kernel), in order."""
    out: dict[tuple[str, str], list[RunRow]] = {}
    for r in rows:
        out.setdefault((r.descriptor, r.kernel), []).append(r)
    return out


def _grid(title: str, cols: list[str], body: list[tuple[str, list[str]]], first=16, width=10, corner="CD_gate") -> list[str]:
    """A text table; the columns are as wide as their widest cell (at least ``width``)."""
    widths = [max([width, len(c) + 2] + [len(cells[i]) + 2 for _, cells in body]) for i, c in enumerate(cols)]
    lines = [title, "  " + f"{corner:<{first}s}" + "".join(f"{c:>{w}s}" for c, w in zip(cols, widths))]
    for name, cells in body:
        lines.append("  " + f"{name:<{first}s}" + "".join(f"{c:>{w}s}" for c, w in zip(cells, widths)))
    return lines


def _level(rows: list[RunRow]) -> float:
    return rows[0].interval_args()["level"] if rows else 0.95


def _cells(rows: list[RunRow], key: str, level: float) -> list[str]:
    return [report.with_interval(r.metrics, key, level) for r in rows]


def table_counts(rows: list[RunRow], suffix="") -> str:
    """Thesis Table 4.1 across CD gates: samples per TNUD class, gates as columns."""
    cols = [setting_label(r) for r in rows]
    body = []
    for split, name in (("train", "training"), ("test", "prediction")):
        for cls, cname in (("uniform", "uniform"), ("non_uniform", "non-uniform")):
            body.append((f"{name} {cname}", [_fmt(r.m(f"n.{split}.{cls}"), 0) for r in rows]))
    return "\n".join(_grid(f"Samples per TNUD class (thesis Table 4.1){suffix}", cols, body, first=24))


RMSE_ROWS = (("TNUD uniform", "tnud.uniform.rmse"), ("TNUD non-uniform", "tnud.non_uniform.rmse"),
             ("TNUD all", "tnud.all.rmse"), ("no TNUD", "pooled.all.rmse"))
BASELINE_ROWS = (("constant", "constant.all.rmse"), ("per-class const.", "class_constant.all.rmse"),
                 ("persistence", "persistence.all.rmse"), ("truth reference", "reference.all.rmse"),
                 ("noise floor", "floor.rmse"))


def table_rmse(rows: list[RunRow], suffix="") -> str:
    """Thesis Table 4.3 across CD gates: test RMSE (g) with TNUD per class and without TNUD, then the baselines
    (all samples) the runs logged; every cell with its interval where the run logged one."""
    level = _level(rows)
    pct = f"{100 * level:g}%"
    body = [(name, _cells(rows, key, level)) for name, key in RMSE_ROWS]
    for name, key in BASELINE_ROWS:
        cells = _cells(rows, key, level)
        if any(c != "-" for c in cells):
            body.append((name, cells))
    title = (f"Test RMSE, g (thesis Table 4.3){suffix}; out-of-fold where split.folds > 1; mean [{pct} interval] "
             "-- exploratory")
    return "\n".join(_grid(title, [setting_label(r) for r in rows], body, first=24))


def table_difference(rows: list[RunRow], suffix="") -> str | None:
    """The paired difference TNUD - no TNUD per gate (from the same predictions); None when no run logged it."""
    level = _level(rows)
    body = [(name, _cells(rows, key, level)) for name, key in (
        ("RMSE uniform", "diff.tnud_minus_pooled.uniform.rmse"), ("RMSE non-uniform", "diff.tnud_minus_pooled.non_uniform.rmse"),
        ("RMSE all", "diff.tnud_minus_pooled.all.rmse"), ("NLPD all, nats", "diff.tnud_minus_pooled.all.nlpd"))]
    if all(c == "-" for _, cells in body for c in cells):
        return None
    title = f"Paired difference, TNUD - no TNUD, per CD_gate (negative: TNUD better){suffix} -- exploratory"
    return "\n".join(_grid(title, [setting_label(r) for r in rows], body, first=24))


def table_calibration(rows: list[RunRow], suffix="") -> str | None:
    """Calibration per gate, all samples: the 95 % interval's coverage and the NLPD (nats) of both GPs, with
    intervals; None when no run logged them."""
    level = _level(rows)
    body = [(name, _cells(rows, key, level)) for name, key in (
        ("TNUD coverage95", "tnud.all.coverage95"), ("TNUD NLPD, nats", "tnud.all.nlpd"),
        ("no TNUD coverage95", "pooled.all.coverage95"), ("no TNUD NLPD, nats", "pooled.all.nlpd"))]
    if all(c == "-" for _, cells in body for c in cells):
        return None
    title = f"Calibration, all samples (coverage of the 95% predictive interval; NLPD){suffix} -- exploratory"
    return "\n".join(_grid(title, [setting_label(r) for r in rows], body, first=24))


def primary_selection(selection: Selection, n_groups: int) -> bool:
    """Whether a selection's difference is the primary comparison (:func:`tcp.core.contracts.is_primary`): every
    pick has TNUD on and every candidate was trained with ``split=blocked``, in one (descriptor, kernel) group."""
    return (n_groups == 1 and bool(selection.picks)
            and all(contracts.is_primary(c.split_kind, p.tnud_enabled) for c in selection.candidates
                    for p in selection.picks.values()))


def selection_text(sel: Selection | NoPick, title: str, with_group: bool = False, primary: bool = False) -> str:
    """The per-fold picks (validation objective of every candidate, ``*`` the pick) and the outer-fold result."""
    if isinstance(sel, NoPick):
        return f"{title}\n  no pick: {sel}"
    if sel.lone:
        r = sel.candidates[0]
        return f"{title}\n  one run ({setting_label(r, with_group)}, {r.name}): nothing to select; its result is the table's"
    key = sel.candidates[0].validation_key
    keys = {r.validation_key for r in sel.candidates}
    cols = [setting_label(r, with_group) for r in sel.candidates]
    body = []
    for j in sel.steps:
        cells = [(_fmt(sel.val[j][r.run_id]) + ("*" if sel.picks[j] is r else " ")) for r in sel.candidates]
        body.append((str(j), cells + [setting_label(sel.picks[j], with_group)]))
    lines = _grid(f"{title}\n  lowest {key if len(keys) == 1 else 'fold.val.<objective>'} per outer fold, on inner folds of "
                  "its training rows (never its test rows); * the pick", cols + ["picked"], body, first=12, corner="outer fold")
    best = sel.most_picked()
    n = sel.pick_counts()[best.run_id]
    lines.append(f"  picked in most outer folds: {setting_label(best, with_group)} ({best.name}, {best.run_id}; "
                 f"{n} of {len(sel.steps)})")
    res = sel.result
    if isinstance(res, CompareError):
        lines.append(f"  no outer-fold result: {res}")
    elif res is not None:
        pct = f"{100 * res['level']:g}%"
        lines.append(f"  outer-fold RMSE of the selection: {fmt_interval(*res['rmse'])} g ({res['n']} rows, each outer "
                     f"fold's from the run picked for it; {pct} interval: bootstrap of {res['block_length']:g} m distance "
                     "blocks, stratified by run)")
        lines.append(f"  no TNUD (pooled GP), same rows: {fmt_interval(*res['pooled_rmse'])} g")
        label = ("PRIMARY comparison (TNUD-gated at the CD_gate picked on validation - no TNUD, all samples, RMSE, "
                 "split=blocked)" if primary else "exploratory")
        lines.append(f"  selection - no TNUD, same rows: {fmt_interval(*res['diff'])} g  [{label}]")
    return "\n".join(lines)


def table_descriptor_kernel(rows: list[RunRow], selections: dict | None = None) -> str | None:
    """Per descriptor x kernel: the outer-fold RMSE of the setting picked on validation, its picks, no TNUD on
    the same rows and the paired difference; None when all runs share descriptor and kernel."""
    g = groups(rows)
    if len(g) < 2:
        return None
    selections = selections or {}
    head = ("descriptor", "kernel", "picked on validation", "picks per outer fold", "no TNUD, same rows", "picked - no TNUD")
    body = []
    for (d, k), rs in g.items():
        sel = selections.get((d, k))
        res = getattr(sel, "result", None)
        if isinstance(sel, Selection) and isinstance(res, dict):
            picks = ",".join(setting_label(sel.picks[j]) for j in sel.steps)
            body.append((d or "?", k or "?", fmt_interval(*res["rmse"]), picks, fmt_interval(*res["pooled_rmse"]),
                         fmt_interval(*res["diff"])))
        elif isinstance(sel, Selection) and sel.lone:
            r = sel.candidates[0]
            level = r.interval_args()["level"]
            body.append((d or "?", k or "?", report.with_interval(r.metrics, r.objective, level), f"{setting_label(r)} (one run)",
                         report.with_interval(r.metrics, "pooled.all.rmse", level),
                         report.with_interval(r.metrics, "diff.tnud_minus_pooled.all.rmse", level) if r.tnud_enabled else "-"))
        else:
            body.append((d or "?", k or "?", "no pick", "-", "-", "-"))
    widths = [max(len(h), *(len(b[i]) for b in body)) + 2 for i, h in enumerate(head)]
    lines = ["RMSE, g, by descriptor x kernel, all samples: the setting picked on validation (outer folds) -- exploratory",
             "  " + "".join(f"{h:<{w}s}" for h, w in zip(head, widths))]
    lines += ["  " + "".join(f"{c:<{w}s}" for c, w in zip(b, widths)) for b in body]
    return "\n".join(lines)


def detection_rows(rows: list[RunRow]) -> list[dict]:
    """TNUD precision/recall per CD gate from the runs' ``detection.cd<g>.*`` metrics (first run wins)."""
    found: dict[float, dict] = {}
    for r in rows:
        per: dict[float, dict] = {}
        for key, v in r.metrics.items():
            m = _DETECTION.match(key)
            if m:
                per.setdefault(round(float(m["gate"]), 6), {})[m["what"]] = float(v)
        for g, d in per.items():
            found.setdefault(g, d)
    return [{"cd_gate": g, "precision": found[g].get("precision", float("nan")),
             "recall": found[g].get("recall", float("nan"))} for g in sorted(found)]


def table_detection(det: list[dict]) -> str | None:
    if not det:
        return None
    lines = ["TNUD against the simulator's ground truth, per CD_gate",
             f"  {'CD_gate':>8s}{'precision':>11s}{'recall':>9s}"]
    for d in det:
        lines.append(f"  {d['cd_gate']:>8g}{_fmt(d['precision'], 3):>11s}{_fmt(d['recall'], 3):>9s}")
    return "\n".join(lines)


def runs_split_text(rows: list[RunRow]) -> str:
    """The runs' split in words (:func:`tcp.core.contracts.split_text` of each run's logged ``split.*`` params,
    with its ``validation_folds``), each distinct one once."""
    seen = []
    for r in rows:
        if "split.kind" not in r.params:
            text = "not logged (runs of an older tcp)"
        else:
            split = {k.removeprefix("split."): _param_value(v) for k, v in r.params.items() if k.startswith("split.")}
            n = r.metrics.get("split.folds_total")
            if n is None:  # a run that did not log its folds: as many as it asked for
                folds = split.get("folds", 1)
                n = (folds if isinstance(folds, int) else 2) * int(split.get("repeats", 1))
            text = f"{contracts.split_text(split, int(n))}, validation_folds={split.get('validation_folds', 0)}"
        if text not in seen:
            seen.append(text)
    return "; ".join(seen) if len(seen) == 1 else "differs between runs: " + " | ".join(seen)


def _param_value(text):
    """A logged param's value as the config had it: an int, a float, None, or the text."""
    for cast in (int, float):
        try:
            return cast(text)
        except (TypeError, ValueError):
            pass
    return None if text in ("None", "null") else text


def build_selections(rows: list[RunRow], histories: dict) -> dict:
    """Every selection the comparison makes: one per (descriptor, kernel) group (key ``(d, k)``), per
    descriptor (key ``("descriptor", d)``) and across all runs (key ``"all"``); the same candidates share
    one :class:`Selection` (or :class:`NoPick`)."""
    made: dict = {}

    def select(candidates, scope):
        key = tuple(r.run_id for r in candidates)
        if key not in made:
            made[key] = try_select(candidates, histories, scope)
        return made[key]

    out = {}
    for (d, k), rs in groups(rows).items():
        out[(d, k)] = select(rs, f"{d or '?'} / {k or '?'}")
    for d in sorted({r.descriptor for r in rows}):
        out[("descriptor", d)] = select([r for r in rows if r.descriptor == d], f"descriptor {d or '?'}")
    out["all"] = select(list(rows), "all runs")
    return out


def picked_run(sel) -> RunRow | None:
    """The run a figure shows: the one picked in most outer folds (the lone run of a group of one); None
    without a pick."""
    return sel.most_picked() if isinstance(sel, Selection) else None


def comparison_text(rows: list[RunRow], header: str = "", selections: dict | None = None) -> str:
    """All the comparison tables as one text (``selections``: :func:`build_selections`, with results)."""
    selections = selections if selections is not None else build_selections(rows, {})
    parts = [header] if header else []
    parts.append(f"split (as the runs logged it): {runs_split_text(rows)}\n"
                 "Every cell is exploratory except a selection's PRIMARY line: TNUD-gated at the CD_gate picked on "
                 "validation against no TNUD, all samples, RMSE, split=blocked.")
    g = groups(rows)
    for (d, k), rs in g.items():
        suffix = f" -- {d or '?'} / {k or '?'}" if len(g) > 1 else ""
        parts.append(table_counts(rs, suffix))
        parts.append(table_rmse(rs, suffix))
        for extra in (table_difference(rs, suffix), table_calibration(rs, suffix)):
            if extra:
                parts.append(extra)
        sel = selections[(d, k)]
        parts.append(selection_text(sel, f"Selection on validation{suffix or ''}".replace(" -- ", ", "),
                                    primary=isinstance(sel, Selection) and primary_selection(sel, len(g))))
    if len(g) > 1:
        parts.append(table_descriptor_kernel(rows, selections))
        parts.append(selection_text(selections["all"], "Selection on validation across all runs", with_group=True))
    det = table_detection(detection_rows(rows))
    if det:
        parts.append(det)
    picked = picked_run(selections["all"])
    if picked is not None:
        parts.append(f"picked run (Fig. 4.5/4.6): {picked.name} ({picked.run_id}), descriptor {picked.descriptor or '?'}, "
                     f"kernel {picked.kernel or '?'}, CD_gate {setting_label(picked)}")
    else:
        parts.append("no picked run: Fig. 4.5/4.6 and the texture PCA need a pick on validation; " + HOW_TO_PICK)
    return "\n\n".join(parts)


# --------------------------------------------------------------------------------------------------
# figures and files


def plot_rmse_vs_gate(rows: list[RunRow], path) -> Path:
    """Thesis Fig. 4.4: test RMSE against CD_gate, with and without TNUD, one pair of lines per group; error
    bars where the runs logged intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    g = groups(rows)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    any_bars = False
    for (d, k), rs in g.items():
        rs = [r for r in rs if r.cd_gate is not None]
        if not rs:
            continue
        rs.sort(key=lambda r: r.cd_gate)
        x = np.array([r.cd_gate for r in rs])
        lo_name, hi_name = ci_names(_level(rs))
        tag = f" ({d}/{k})" if len(g) > 1 else ""
        color = None
        for key, style, name, alpha in (("tnud.all.rmse", "o-", "TNUD", 1.0), ("pooled.all.rmse", "s--", "no TNUD", 0.7)):
            v = np.array([r.m(key) for r in rs])
            lo = np.array([r.m(f"{key}.{lo_name}") for r in rs])
            hi = np.array([r.m(f"{key}.{hi_name}") for r in rs])
            yerr = np.vstack([v - lo, hi - v]) if np.isfinite(lo).all() and np.isfinite(hi).all() else None
            any_bars = any_bars or yerr is not None
            shift = 0.0 if yerr is None or key == "tnud.all.rmse" else 0.004  # keep the two error bars apart
            bars = ax.errorbar(x + shift, v, yerr=yerr, fmt=style, color=color, alpha=alpha, capsize=3, label=name + tag)
            color = bars.lines[0].get_color()
    ax.set_xlabel("CD_gate")
    ax.set_ylabel("test RMSE, g")
    ax.set_title("RMSE against CD_gate (thesis Fig. 4.4)" + ("\nbars: intervals of each RMSE; a gap is judged by the "
                                                               "paired difference" if any_bars else ""), fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)

    return report.save_figure(fig, path)


def plot_picked_predictions(predictions: Predictions, picked: RunRow, path) -> Path | None:
    """Thesis Fig. 4.5/4.6 for the picked run, from its ``predictions.csv`` artifact (its first repeat's rows);
    None if it has none."""
    import numpy as np

    df = predictions[picked.run_id]
    if df is None:
        return None
    if "repeat" in df.columns:
        df = df[df["repeat"] == df["repeat"].min()]
    label = df["non_uniform"].astype(str).str.lower().isin(("true", "1", "1.0")).to_numpy()
    title = (f"picked on validation: {picked.name}: {picked.descriptor}/{picked.kernel}, CD_gate={_gate(picked.cd_gate)}"
             + ("" if picked.tnud_enabled else " (pooled GP)"))
    return report.plot_predictions(df["y"].to_numpy(float), df["mean"].to_numpy(float),
                                   df["std_y"].to_numpy(float), np.asarray(label), path, title=title)


def fetch_texture_pca(client, rows: list[RunRow], out: Path, selections: dict | None = None) -> list[Path]:
    """Thesis Fig. 4.3 per descriptor: the ``texture_pca.png`` artifact of the run picked on validation for
    each descriptor (the lone run of a descriptor with one), copied into ``out`` as
    ``texture_pca_<descriptor>.png``; descriptors without a pick, and runs without the artifact, are passed over."""
    import shutil

    selections = selections if selections is not None else build_selections(rows, {})
    written = []
    for d in sorted({r.descriptor for r in rows}):
        picked = picked_run(selections.get(("descriptor", d)))
        if picked is None:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            local = _download(client, picked.run_id, "texture_pca.png", tmp)
            if local is None:
                continue
            target = out / f"texture_pca_{safe_name(d or 'descriptor')}.png"  # the tag is the server's: sanitised
            with atomic_path(target) as t:
                shutil.copyfile(local, t)
            written.append(target)
    return written


def write_runs_csv(rows: list[RunRow], path) -> Path:
    """One row per run: its settings and its summary metrics (not the per-fold ``fold.*`` histories, whose
    last value is all a search returns)."""
    import pandas as pd

    keys = sorted({k for r in rows for k in r.metrics if not k.startswith(("time.", "gp.", "fold."))})
    frame = pd.DataFrame([{"run_id": r.run_id, "name": r.name, "descriptor": r.descriptor, "kernel": r.kernel,
                           "cd_gate": r.cd_gate, "tnud_enabled": r.tnud_enabled, "folds_digest": r.folds_digest,
                           **{k: r.metrics.get(k) for k in keys}} for r in rows])
    path = Path(path)
    with atomic_path(path) as tmp:
        frame.to_csv(tmp, index=False)
    return path


def score_selections(selections: dict, predictions) -> None:
    """Fill in each selection's outer-fold result (:func:`score_outer_folds`, with the first candidate's
    ``intervals`` settings); a selection whose picked predictions cannot be read gets the CompareError."""
    for sel in {id(s): s for s in selections.values()}.values():
        if not isinstance(sel, Selection) or not sel.picks:
            continue
        try:
            frame = outer_fold_rows(sel, predictions)
            sel.result = score_outer_folds(frame, **sel.candidates[0].interval_args())
        except CompareError as e:
            sel.result = e


def compare(target: str, tracking_uri: str | None = None, out: str | Path | None = None,
            log_to_parent: bool = True) -> tuple[str, Path]:
    """Run the comparison; returns (text, output folder). See the module docstring."""
    client, uri = _client(tracking_uri)
    parent, rows, label = load_runs(client, target)
    out = Path(out) if out is not None else Path("outputs") / "compare" / label
    out.mkdir(parents=True, exist_ok=True)
    header = (f"Comparison of {len(rows)} run(s) of "
              + (f"parent run {parent.info.run_name or ''} ({parent.info.run_id})" if parent else f"experiment {target!r}")
              + f"\ntracking URI: {uri}")
    selections = build_selections(rows, validation_histories(client, rows))
    predictions = Predictions(client)
    score_selections(selections, predictions)
    text = comparison_text(rows, header, selections)
    write_runs_csv(rows, out / "runs.csv")
    if any(r.cd_gate is not None for r in rows):
        plot_rmse_vs_gate(rows, out / "rmse_vs_cd_gate.png")
    picked = picked_run(selections["all"])
    if picked is not None and plot_picked_predictions(predictions, picked, out / "prediction_vs_truth_picked.png") is None:
        text += f"\n\n(no predictions.csv artifact in the picked run {picked.run_id}: Fig. 4.5/4.6 skipped)"
    fetch_texture_pca(client, rows, out, selections)
    with atomic_path(out / "compare.txt") as tmp:
        tmp.write_text(text + "\n")
    if parent is not None and log_to_parent:
        client.log_artifacts(parent.info.run_id, str(out), artifact_path="compare")
    return text, out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="tcp compare",
        description="Compare the child runs of a sweep's parent run (or all runs of an experiment): thesis "
                    "Tables 4.1/4.3 across CD gates with intervals, paired differences and calibration, the setting "
                    "picked on validation per outer fold and its outer-fold result, descriptor x kernel, TNUD "
                    "precision/recall, Fig. 4.4 and Fig. 4.5/4.6 of the picked run.")
    p.add_argument("target", help="parent run id of a sweep, or an experiment name")
    p.add_argument("--tracking-uri", default=None,
                   help="MLflow tracking URI (default sqlite:///<cwd>/outputs/mlflow.db)")
    p.add_argument("--out", default=None, help="output folder (default outputs/compare/<id>)")
    p.add_argument("--no-log", action="store_true", help="do not log the results to the parent run")
    args = p.parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        text, out = compare(args.target, args.tracking_uri, args.out, log_to_parent=not args.no_log)
    except TcpError as e:
        print(f"tcp compare: error: {e}", file=sys.stderr)
        return 1
    print(text)
    print(f"\nwritten to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
