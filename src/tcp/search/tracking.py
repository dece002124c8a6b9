"""A search in MLflow: the sweep's parent run (made by :class:`tcp.reporting.tracking.sweep.MlflowSweepCallback`
before the sweeper starts) is the study's run of this command, and each trial's job is a child of it.

:class:`StudyRuns` adds the search's fields: on the parent the study (name, storage, sampler, seed, the space, how
many trials it had before this command), then its best value and params and the refitted setting's test figure
with its interval; on each child the trial (number, state, params, validation value, error) and a name saying
what it changes (``trial 7: tnud.cd_gate=0.41 regressor/kernel=matern52``).
"""

from __future__ import annotations

import logging
from functools import partial
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tcp.search.space import Space, describe
from tcp.search.study import Outcome, SearchSettings

log = logging.getLogger(__name__)

TRIAL_TAG = "tcp.search.trial"  # on a child: the trial's number
REFIT_TAG = "tcp.search.refit"  # on the refit's child: "true"
STUDY_TAG = "tcp.search.study"  # on the parent and every child: the study's name


def trial_name(outcome: Outcome) -> str:
    """``trial 7: tnud.cd_gate=0.41 regressor/kernel=matern52``."""
    return f"trial {outcome.number}: {describe(outcome.params)}"


class StudyRuns:
    """The parent run of the search and its children, through ``MlflowClient``; a no-op without tracking.

    Every write is best effort: MLflow failing never stops the study (the storage holds its state)."""

    def __init__(self, config: Any, sweep_dir: Path):
        from tcp.core.uri import resolve_uri, tracking_settings  # deferred: MLflow's side, only for a tracked study
        from tcp.reporting.tracking.store import _tracking_section  # deferred: MLflow, only for a tracked study
        from tcp.reporting.tracking.sweep import _read_parent_run_id  # deferred: MLflow, only for a tracked study

        section = _tracking_section(config)
        self.uri: str | None = resolve_uri(section) if tracking_settings(section).enabled else None
        self.parent_id: str = (_read_parent_run_id(sweep_dir) or "") if self.uri is not None else ""
        self.study = ""

    @property
    def active(self) -> bool:
        return self.uri is not None and bool(self.parent_id)

    def _client(self) -> Any:
        from tcp.reporting.tracking.store import _client  # deferred: MLflow, only for a tracked study

        return _client(str(self.uri))

    def start(self, s: SearchSettings, space: Space, had_trials: int) -> None:
        """The study's fields on the parent run, which is named ``study <name>``."""
        self.study = s.study_name
        if not self.active:
            return
        from tcp.reporting.tracking.store import _log_params, _log_tags  # deferred: MLflow, only for a tracked study

        params = {
            "search.study": s.study_name,
            "search.storage": s.storage,
            "search.sampler": s.sampler,
            "search.seed": s.seed,
            "search.n_startup_trials": s.n_startup_trials,
            "search.n_trials": s.n_trials,
            "search.n_jobs": s.n_jobs,
            "search.direction": s.direction,
            "search.trials_before": had_trials,
            **{f"search.space.{k}": v for k, v in space.as_text().items()},
        }
        self._safely(_log_params, self.parent_id, params)
        self._safely(_log_tags, self.parent_id, {STUDY_TAG: s.study_name})
        self._safely("update_run", self.parent_id, name=f"study {s.study_name}")

    def children(self) -> dict[str, list[Any]]:
        """The parent's child runs by Hydra job number (:func:`tcp.reporting.tracking.sweep._runs_by_num`)."""
        if not self.active:
            return {}
        from tcp.reporting.tracking.sweep import _runs_by_num  # deferred: MLflow, only for a tracked study

        out: dict[str, list[Any]] = {}
        try:
            client = self._client()
            out.update(_runs_by_num(client, client.get_run(self.parent_id)))
        except Exception:  # no children found: the trials' fields stay in the study
            log.exception("could not read the child runs of parent run %s", self.parent_id)
        return out

    def trials_done(self, outcomes: list[Outcome]) -> None:
        """Each trial's fields on its job's child run (the last attempt), and its name."""
        if not self.active or not outcomes:
            return
        from tcp.reporting.tracking.store import _log_tags  # deferred: MLflow, only for a tracked study

        children = self.children()
        for o in outcomes:
            runs = children.get(str(o.job_num)) if o.job_num is not None else None
            run_id = runs[-1].info.run_id if runs else self._failed_child(o)
            if run_id is None:
                continue
            tags = {TRIAL_TAG: o.number, "tcp.search.state": o.state, STUDY_TAG: self.study}
            tags.update({f"search.param.{k}": v for k, v in o.params.items()})
            if o.error:
                tags["tcp.search.error"] = o.error
            self._safely(_log_tags, run_id, tags)
            if o.value is not None:
                self._safely("log_metric", run_id, "search.validation", o.value)
            self._safely("update_run", run_id, name=trial_name(o))

    def _failed_child(self, o: Outcome) -> str | None:
        """A FAILED child run for a trial that never started one (its config did not compose, or its job was
        refused before its run opened), so that MLflow lists every trial."""
        from tcp.reporting.tracking.sweep import PARENT_RUN_ID_TAG  # deferred: MLflow, only for a tracked study

        try:
            client = self._client()
            experiment = client.get_run(self.parent_id).info.experiment_id
            run = client.create_run(experiment, run_name=trial_name(o), tags={PARENT_RUN_ID_TAG: self.parent_id})
            client.set_terminated(run.info.run_id, "FAILED")
            return str(run.info.run_id)
        except Exception:
            log.exception("could not record failed trial %d in MLflow", o.number)
            return None

    def refit_done(self, job_num: int, best: Outcome, result: Mapping[str, Any] | None) -> None:
        """The refit's child named and tagged; its test figure with the interval on the parent."""
        if not self.active:
            return
        from tcp.reporting.tracking.store import _log_tags  # deferred: MLflow, only for a tracked study

        runs = self.children().get(str(job_num)) or []
        for run in runs[-1:]:
            self._safely(_log_tags, run.info.run_id, {REFIT_TAG: "true", STUDY_TAG: self.study})
            self._safely("update_run", run.info.run_id, name=f"refit of trial {best.number}")
        metrics = {"search.best_value": best.value}
        if result is not None:
            metrics.update({f"search.test.{k}": result[k] for k in ("value", "low", "high")})
        tags = {"search.best_trial": best.number, "search.best_params": describe(best.params)}
        if result is not None:
            tags["search.test.metric"] = result["metric"]
        self._safely(_log_tags, self.parent_id, tags)
        for k, v in metrics.items():
            if v is not None:
                self._safely("log_metric", self.parent_id, k, float(v))

    def finish(self, counts: Mapping[str, int]) -> None:
        """The study's counts on the parent, which ends FINISHED: a trial that failed is part of a search that
        went on (its job marked the parent FAILED, as a failed job of a grid does)."""
        if not self.active:
            return
        for k, v in counts.items():
            self._safely("log_metric", self.parent_id, f"search.trials.{k.lower()}", float(v))
        self._safely("set_terminated", self.parent_id, "FINISHED")

    def _safely(self, write: Any, *args: Any, **kwargs: Any) -> None:
        """``write(client, *args, **kwargs)``, or the client's method of that name; an error is logged."""
        try:
            client = self._client()
            (getattr(client, write) if isinstance(write, str) else partial(write, client))(*args, **kwargs)
        except Exception:  # the study's storage holds the search's state; MLflow's copy is a record
            log.exception("could not write the search's fields to MLflow (parent run %s)", self.parent_id)
