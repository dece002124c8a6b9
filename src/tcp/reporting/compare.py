"""``tcp compare``: compare the child runs of one sweep (or all runs of an experiment) in MLflow.

Prints, writes to ``--out`` (default ``outputs/compare/<id>``) and -- when given a parent run --
logs under the parent's ``compare/`` artifact folder:

* thesis Table 4.1 across CD gates (training / prediction samples per TNUD class, gates as columns),
* thesis Table 4.3 across CD gates (test RMSE: TNUD uniform, non-uniform, all; no TNUD),
  one pair of tables per (descriptor, kernel) when the runs differ in those,
* a descriptor x kernel table of the best TNUD and the no-TNUD RMSE, when the runs differ in them,
* TNUD precision / recall against the simulator's ground truth per CD gate,
* ``rmse_vs_cd_gate.png`` (thesis Fig. 4.4) and ``prediction_vs_truth_best.png`` (Fig. 4.5/4.6, from
  the best run's ``predictions.csv`` artifact), ``texture_pca_<descriptor>.png`` (Fig. 4.3: PCA of the
  texture features coloured by terrain type, the best run of each descriptor), plus ``compare.txt`` and
  ``runs.csv``.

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
from dataclasses import dataclass, field
from pathlib import Path

from tcp.errors import TcpError
from tcp.io import safe_name
from tcp.reporting import report
from tcp.uri import resolve_uri, sqlite_path

PARENT_TAG = "mlflow.parentRunId"
_DETECTION = re.compile(r"^detection\.cd(?P<gate>[0-9.]+)\.(?P<what>precision|recall)$")
_PROGRESS_ENV = "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"
_RUN_ID = re.compile(r"^[0-9a-f]{32}$")


class CompareError(TcpError, ValueError):
    """A comparison that cannot be made: unknown run or experiment, no child runs."""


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

    def m(self, key: str) -> float:
        v = self.metrics.get(key)
        return float("nan") if v is None else float(v)

    @property
    def score(self) -> float:
        """The run's objective: TNUD all-sample RMSE when TNUD is on, else the pooled one."""
        v = self.m("tnud.all.rmse") if self.tnud_enabled else float("nan")
        return v if math.isfinite(v) else self.m("pooled.all.rmse")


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
    if _RUN_ID.match(target):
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


# --------------------------------------------------------------------------------------------------
# tables


def _fmt(v, nd=4) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{nd}f}"


def _gate(g) -> str:
    return "-" if g is None else f"{g:g}"


def groups(rows: list[RunRow]) -> dict[tuple[str, str], list[RunRow]]:
    """Rows grouped by (descriptor, kernel), in order."""
    out: dict[tuple[str, str], list[RunRow]] = {}
    for r in rows:
        out.setdefault((r.descriptor, r.kernel), []).append(r)
    return out


def _grid(title: str, cols: list[str], body: list[tuple[str, list[str]]], first=16, width=10) -> list[str]:
    lines = [title, "  " + f"{'CD_gate':<{first}s}" + "".join(f"{c:>{width}s}" for c in cols)]
    for name, cells in body:
        lines.append("  " + f"{name:<{first}s}" + "".join(f"{c:>{width}s}" for c in cells))
    return lines


def table_counts(rows: list[RunRow], suffix="") -> str:
    """Thesis Table 4.1 across CD gates: samples per TNUD class, gates as columns."""
    cols = [_gate(r.cd_gate) for r in rows]
    body = []
    for split, name in (("train", "training"), ("test", "prediction")):
        for cls, cname in (("uniform", "uniform"), ("non_uniform", "non-uniform")):
            body.append((f"{name} {cname}", [_fmt(r.m(f"n.{split}.{cls}"), 0) for r in rows]))
    return "\n".join(_grid(f"Samples per TNUD class (thesis Table 4.1){suffix}", cols, body, first=24))


def table_rmse(rows: list[RunRow], suffix="") -> str:
    """Thesis Table 4.3 across CD gates: test RMSE (g) with TNUD per class and without TNUD."""
    cols = [_gate(r.cd_gate) for r in rows]
    body = [
        ("TNUD uniform", [_fmt(r.m("tnud.uniform.rmse")) for r in rows]),
        ("TNUD non-uniform", [_fmt(r.m("tnud.non_uniform.rmse")) for r in rows]),
        ("TNUD all", [_fmt(r.m("tnud.all.rmse")) for r in rows]),
        ("no TNUD", [_fmt(r.m("pooled.all.rmse")) for r in rows]),
    ]
    return "\n".join(_grid(f"Test RMSE, g (thesis Table 4.3){suffix}", cols, body, first=24))


def table_descriptor_kernel(rows: list[RunRow]) -> str | None:
    """Best TNUD RMSE (over CD gates) / no-TNUD RMSE per descriptor x kernel; None when all runs agree."""
    descriptors = sorted({r.descriptor for r in rows})
    kernels = sorted({r.kernel for r in rows})
    if len(descriptors) < 2 and len(kernels) < 2:
        return None
    g = groups(rows)
    width = max(22, max(len(k) for k in kernels) + 2)
    lines = ["Test RMSE, g, by descriptor x kernel: TNUD (best CD_gate) / no TNUD",
             "  " + f"{'descriptor':<16s}" + "".join(f"{k:>{width}s}" for k in kernels)]
    for d in descriptors:
        cells = []
        for k in kernels:
            rs = g.get((d, k))
            if not rs:
                cells.append("-")
                continue
            tn = [r for r in rs if r.tnud_enabled and math.isfinite(r.m("tnud.all.rmse"))]
            best = min(tn, key=lambda r: r.m("tnud.all.rmse")) if tn else None
            pooled = [r.m("pooled.all.rmse") for r in rs if math.isfinite(r.m("pooled.all.rmse"))]
            t = f"{_fmt(best.m('tnud.all.rmse'))}@{_gate(best.cd_gate)}" if best else "-"
            cells.append(f"{t} / {_fmt(min(pooled) if pooled else None)}")
        lines.append("  " + f"{d:<16s}" + "".join(f"{c:>{width}s}" for c in cells))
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


def best_run(rows: list[RunRow]) -> RunRow | None:
    scored = [r for r in rows if math.isfinite(r.score)]
    return min(scored, key=lambda r: r.score) if scored else None


def comparison_text(rows: list[RunRow], header: str = "") -> str:
    """All the comparison tables as one text."""
    parts = [header] if header else []
    g = groups(rows)
    for (d, k), rs in g.items():
        suffix = f" -- {d or '?'} / {k or '?'}" if len(g) > 1 else ""
        parts.append(table_counts(rs, suffix))
        parts.append(table_rmse(rs, suffix))
    for extra in (table_descriptor_kernel(rows), table_detection(detection_rows(rows))):
        if extra:
            parts.append(extra)
    best = best_run(rows)
    if best is not None:
        parts.append(f"best run: {best.name} ({best.run_id}), descriptor {best.descriptor or '?'}, kernel "
                     f"{best.kernel or '?'}, CD_gate {_gate(best.cd_gate)}, RMSE {_fmt(best.score)} g")
    return "\n\n".join(parts)


# --------------------------------------------------------------------------------------------------
# figures and files


def plot_rmse_vs_gate(rows: list[RunRow], path) -> Path:
    """Thesis Fig. 4.4: test RMSE against CD_gate, with and without TNUD, one pair of lines per group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = groups(rows)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for (d, k), rs in g.items():
        rs = [r for r in rs if r.cd_gate is not None]
        if not rs:
            continue
        rs.sort(key=lambda r: r.cd_gate)
        x = [r.cd_gate for r in rs]
        tag = f" ({d}/{k})" if len(g) > 1 else ""
        line, = ax.plot(x, [r.m("tnud.all.rmse") for r in rs], "o-", label="TNUD" + tag)
        ax.plot(x, [r.m("pooled.all.rmse") for r in rs], "s--", color=line.get_color(), alpha=0.7,
                label="no TNUD" + tag)
    ax.set_xlabel("CD_gate")
    ax.set_ylabel("test RMSE, g")
    ax.set_title("RMSE against CD_gate (thesis Fig. 4.4)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)

    return report.save_figure(fig, path)


def plot_best_predictions(client, best: RunRow, path) -> Path | None:
    """Thesis Fig. 4.5/4.6 for the best run, from its ``predictions.csv`` artifact (None if it has none)."""
    import numpy as np
    import pandas as pd

    old = os.environ.get(_PROGRESS_ENV)
    os.environ[_PROGRESS_ENV] = "false"  # no download progress bar on stderr
    try:
        with tempfile.TemporaryDirectory() as tmp:
            try:
                local = client.download_artifacts(best.run_id, "predictions.csv", tmp)
            except Exception:
                return None
            df = pd.read_csv(local)
    finally:
        if old is None:
            os.environ.pop(_PROGRESS_ENV, None)
        else:
            os.environ[_PROGRESS_ENV] = old
    label = df["non_uniform"].astype(str).str.lower().isin(("true", "1", "1.0")).to_numpy()
    title = (f"best run {best.name}: {best.descriptor}/{best.kernel}, CD_gate={_gate(best.cd_gate)}"
             + ("" if best.tnud_enabled else " (pooled GP)"))
    return report.plot_predictions(df["y"].to_numpy(float), df["mean"].to_numpy(float),
                                   df["std_y"].to_numpy(float), np.asarray(label), path, title=title)


def fetch_texture_pca(client, rows: list[RunRow], out: Path) -> list[Path]:
    """Thesis Fig. 4.3 per descriptor: the ``texture_pca.png`` artifact of the best run of each descriptor,
    copied into ``out`` as ``texture_pca_<descriptor>.png`` (runs without it are passed over)."""
    import shutil

    written = []
    for d in sorted({r.descriptor for r in rows}):
        best = best_run([r for r in rows if r.descriptor == d])
        if best is None:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            try:
                local = client.download_artifacts(best.run_id, "texture_pca.png", tmp)
            except Exception:
                continue
            target = out / f"texture_pca_{safe_name(d or 'descriptor')}.png"  # the tag is the server's: sanitised
            shutil.copyfile(local, target)
            written.append(target)
    return written


def write_runs_csv(rows: list[RunRow], path) -> Path:
    import pandas as pd

    keys = sorted({k for r in rows for k in r.metrics if not k.startswith(("time.", "gp."))})
    frame = pd.DataFrame([{"run_id": r.run_id, "name": r.name, "descriptor": r.descriptor, "kernel": r.kernel,
                           "cd_gate": r.cd_gate, "tnud_enabled": r.tnud_enabled,
                           **{k: r.metrics.get(k) for k in keys}} for r in rows])
    path = Path(path)
    frame.to_csv(path, index=False)
    return path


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
    text = comparison_text(rows, header)
    (out / "compare.txt").write_text(text + "\n")
    write_runs_csv(rows, out / "runs.csv")
    if any(r.cd_gate is not None for r in rows):
        plot_rmse_vs_gate(rows, out / "rmse_vs_cd_gate.png")
    best = best_run(rows)
    if best is not None and plot_best_predictions(client, best, out / "prediction_vs_truth_best.png") is None:
        text += f"\n\n(no predictions.csv artifact in the best run {best.run_id}: Fig. 4.5/4.6 skipped)"
    fetch_texture_pca(client, rows, out)
    if parent is not None and log_to_parent:
        client.log_artifacts(parent.info.run_id, str(out), artifact_path="compare")
    return text, out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="tcp compare",
        description="Compare the child runs of a sweep's parent run (or all runs of an experiment): thesis "
                    "Tables 4.1/4.3 across CD gates, descriptor x kernel RMSE, TNUD precision/recall, "
                    "Fig. 4.4 and Fig. 4.5/4.6.")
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
