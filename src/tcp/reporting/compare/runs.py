"""The runs a comparison reads from MLflow: the child runs of a sweep's parent (or every run of an experiment) as
:class:`RunRow`, their per-outer-fold validation histories and their ``predictions.csv`` artifacts; and
``runs.csv``, one row per run."""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from tcp.core import contracts
from tcp.core.errors import TcpError
from tcp.core.io import atomic_path, safe_name
from tcp.core.uri import resolve_uri, sqlite_path

PARENT_TAG = "mlflow.parentRunId"
DIGEST_TAG = "split.folds_digest"
_PROGRESS_ENV = "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"
INTERVAL_DEFAULTS = contracts.INTERVAL_DEFAULTS.as_dict()  # for runs that did not log their intervals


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
            if v is None:  # not logged: the default
                continue
            try:
                out[k] = cast(float(v)) if cast is int else cast(v)
            except (TypeError, ValueError):
                pass
        return out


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
    out: dict[str, dict[int, float]] = {}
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


def groups(rows: list[RunRow]) -> dict[tuple[str, str], list[RunRow]]:
    """Rows grouped by (descriptor, kernel), in order."""
    out: dict[tuple[str, str], list[RunRow]] = {}
    for r in rows:
        out.setdefault((r.descriptor, r.kernel), []).append(r)
    return out


def _level(rows: list[RunRow]) -> float:
    return rows[0].interval_args()["level"] if rows else 0.95


def write_runs_csv(rows: list[RunRow], path) -> Path:
    """One row per run: its settings and its summary metrics (not the per-fold ``fold.*`` histories, whose
    last value is all a search returns)."""
    import pandas as pd

    keys = sorted({k for r in rows for k in r.metrics if not k.startswith(("time.", "gp.", "fold."))})
    frame = pd.DataFrame(
        [
            {
                "run_id": r.run_id,
                "name": r.name,
                "descriptor": r.descriptor,
                "kernel": r.kernel,
                "cd_gate": r.cd_gate,
                "tnud_enabled": r.tnud_enabled,
                "folds_digest": r.folds_digest,
                **{k: r.metrics.get(k) for k in keys},
            }
            for r in rows
        ]
    )
    path = Path(path)
    with atomic_path(path) as tmp:
        frame.to_csv(tmp, index=False)
    return path
