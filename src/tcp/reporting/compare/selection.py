"""The selection on validation: in each group of runs, for each outer fold the setting with the lowest
inner-validation objective, never the test rows (:func:`select_on_validation`); and what that pick scored on
the outer folds (:func:`score_outer_folds`, a block bootstrap of each outer fold's rows from the run picked
for it)."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

from tcp.core import contracts
from tcp.model.intervals import BlockBootstrap
from tcp.reporting.compare.runs import DIGEST_TAG, CompareError, RunRow, groups

HOW_TO_PICK = "train the sweep with split.validation_folds=3 (inner folds inside each outer training set) to get a pick"


class NoPick(CompareError):
    """A selection that cannot be made honestly (no validation metrics, different outer folds); the tables
    are still printed, with this message in place of the pick."""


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
    result : dict, CompareError or None
        The outer-fold result (:func:`score_outer_folds`), filled in by :func:`compare` (the error where the
        picked predictions cannot be read).
    """

    scope: str
    candidates: list
    steps: list = field(default_factory=list)
    val: dict = field(default_factory=dict)
    picks: dict = field(default_factory=dict)
    result: dict | CompareError | None = None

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
    parts = [
        f"{'no digest' if d is None else d}: {', '.join(f'{r.name} ({r.run_id})' for r in rs)}"
        for d, rs in by_digest.items()
    ]
    raise NoPick(
        f"the runs do not share their outer folds (tag {DIGEST_TAG}), so their validation scores are "
        f"not comparable; {'; '.join(parts)}. Train every job of the sweep with the same data, split and seed"
    )


def select_on_validation(
    candidates: list[RunRow], histories: dict[str, dict[int, float]], scope: str = ""
) -> Selection:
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
        raise NoPick(
            f"{len(missing)} of {len(candidates)} runs logged no validation metrics ({missing[0].validation_key}): "
            f"{', '.join(f'{r.name} ({r.run_id})' for r in missing)}; tcp compare never picks on test rows; "
            + HOW_TO_PICK
        )
    check_shared_folds(candidates)
    steps = sorted(histories[candidates[0].run_id])
    for r in candidates[1:]:
        if sorted(histories[r.run_id]) != steps:
            raise NoPick(
                f"runs {candidates[0].name} ({candidates[0].run_id}) and {r.name} ({r.run_id}) logged validation "
                f"for different outer folds: steps {steps} and {sorted(histories[r.run_id])}"
            )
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
                raise CompareError(
                    f"predictions.csv of run {r.name} ({r.run_id}) has no column {col!r} "
                    f"(columns: {', '.join(map(str, df.columns))})"
                )
        part = df[df["fold"] == j]
        if part.empty:
            raise CompareError(
                f"predictions.csv of run {r.name} ({r.run_id}) holds no row of outer fold {j}, for which it was picked"
            )
        parts.append(part.assign(picked=r.run_id))
    return pd.concat(parts, ignore_index=True)


def score_outer_folds(
    frame,
    block_length=contracts.INTERVAL_DEFAULTS.block_length,
    replicates=contracts.INTERVAL_DEFAULTS.replicates,
    seed=contracts.INTERVAL_DEFAULTS.seed,
    level=contracts.INTERVAL_DEFAULTS.level,
) -> dict:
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
    boot = BlockBootstrap.from_rows(
        frame["run"].astype(str).to_numpy(),
        frame["s"].to_numpy(float),
        block_length=block_length,
        replicates=replicates,
        seed=seed,
        level=level,
    )
    y, mean, pooled = (frame[c].to_numpy(float) for c in ("y", "mean", "pooled_mean"))
    return {
        "rmse": boot.rmse(y, mean),
        "pooled_rmse": boot.rmse(y, pooled),
        "diff": boot.rmse_difference(y, mean, pooled),
        "n": int(len(frame)),
        "level": float(level),
        "block_length": float(block_length),
    }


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

    out: dict[tuple[str, str] | str, object] = {}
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
