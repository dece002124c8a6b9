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

:func:`compare` and the command line (:func:`main`) are here; the parts are the package's modules:
:mod:`~tcp.reporting.compare.runs` (the runs read from MLflow), :mod:`~tcp.reporting.compare.selection`
(the selection on validation and its outer-fold result), :mod:`~tcp.reporting.compare.tables` (the text)
and :mod:`~tcp.reporting.compare.figures` (the figures).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tcp.core.errors import TcpError
from tcp.core.io import atomic_path
from tcp.reporting.compare.figures import fetch_texture_pca, plot_picked_predictions, plot_rmse_vs_gate
from tcp.reporting.compare.runs import Predictions, _client, load_runs, validation_histories, write_runs_csv
from tcp.reporting.compare.selection import build_selections, picked_run, score_selections
from tcp.reporting.compare.tables import comparison_text


def compare(
    target: str, tracking_uri: str | None = None, out: str | Path | None = None, log_to_parent: bool = True
) -> tuple[str, Path]:
    """Run the comparison; returns (text, output folder). See the module docstring."""
    client, uri = _client(tracking_uri)
    parent, rows, label = load_runs(client, target)
    out = Path(out) if out is not None else Path("outputs") / "compare" / label
    out.mkdir(parents=True, exist_ok=True)
    header = (
        f"Comparison of {len(rows)} run(s) of "
        + (f"parent run {parent.info.run_name or ''} ({parent.info.run_id})" if parent else f"experiment {target!r}")
        + f"\ntracking URI: {uri}"
    )
    selections = build_selections(rows, validation_histories(client, rows))
    predictions = Predictions(client)
    score_selections(selections, predictions)
    text = comparison_text(rows, header, selections)
    write_runs_csv(rows, out / "runs.csv")
    if any(r.cd_gate is not None for r in rows):
        plot_rmse_vs_gate(rows, out / "rmse_vs_cd_gate.png")
    picked = picked_run(selections["all"])
    if (
        picked is not None
        and plot_picked_predictions(predictions, picked, out / "prediction_vs_truth_picked.png") is None
    ):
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
        "precision/recall, Fig. 4.4 and Fig. 4.5/4.6 of the picked run.",
    )
    p.add_argument("target", help="parent run id of a sweep, or an experiment name")
    p.add_argument(
        "--tracking-uri", default=None, help="MLflow tracking URI (default sqlite:///<cwd>/outputs/mlflow.db)"
    )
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
