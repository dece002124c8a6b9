"""The search itself (:func:`run_search`): what ``hydra/sweeper=optuna``'s ``sweep`` does.

1. check the split (:func:`tcp.search.study.check_split`: validation folds, one outer split), read the space,
   open (or resume) the study;
2. ask ``n_jobs`` trials at a time and run them as one batch through the configured launcher (basic: one after
   the other; joblib: in parallel, so a batch lasts as long as its slowest trial and the other workers wait);
   a trial whose config does not compose is FAIL without a job; each job's validation value is told to the
   study, a job that raised or returned NaN is FAIL with its error, and the study goes on;
3. an interrupt (Ctrl-C) tells every trial asked and not yet told FAIL ("interrupted") before it goes on up, so
   the storage never keeps a trial RUNNING; a trial a killed command left RUNNING is marked FAIL on resume;
4. refit the best setting (one more job, without inner folds) and score it once on the outer test rows, with
   its interval; print the summary, write ``<sweep dir>/search.json``, record it all in MLflow
   (:class:`tcp.search.tracking.StudyRuns`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from tcp.search.space import Space, describe, parse_space, trial_overrides
from tcp.search.study import (
    Outcome,
    SearchSettings,
    check_split,
    default_storage,
    job_value,
    one_line,
    open_study,
    search_settings,
    tell,
)
from tcp.search.tracking import StudyRuns

REFIT_OVERRIDES = ("split.validation_folds=0",)
"""The refit scores the outer test rows only: its inner folds would be fitted for nothing."""


class Search:
    """One command's share of a study: the trials it runs, through ``launcher``, with its results."""

    def __init__(self, config: Any, launcher: Any, config_loader: Any, s: SearchSettings, space: Space, study: Any):
        self.config, self.launcher, self.config_loader = config, launcher, config_loader
        self.s, self.space, self.study = s, space, study
        self.runs = StudyRuns(config, Path(str(config.hydra.sweep.dir)))
        self.job = 0  # the next Hydra job number of this command's sweep folder
        self.outcomes: list[Outcome] = []

    def run_trials(self) -> None:
        """``n_trials`` trials, ``n_jobs`` at a time."""
        asked = 0
        while asked < self.s.n_trials:
            trials = [
                self.study.ask(self.space.distributions) for _ in range(min(self.s.n_jobs, self.s.n_trials - asked))
            ]
            asked += len(trials)
            pending = {t.number: t for t in trials}
            try:
                done = self._batch(trials, pending)
            except BaseException as stop:  # Ctrl-C, SystemExit: no trial stays RUNNING
                for t in pending.values():
                    self.outcomes.append(tell(self.study, t, None, f"interrupted: {one_line(stop)}", None))
                raise
            self.outcomes.extend(done)
            self.runs.trials_done(done)

    def _batch(self, trials: list[Any], pending: dict[int, Any]) -> list[Outcome]:
        done: list[Outcome] = []
        batch: list[tuple[Any, list[str]]] = []
        for t in trials:
            overrides = trial_overrides(self.space, t.params)
            try:  # as Hydra's own sweepers check a batch before they launch it
                self.config_loader.load_sweep_config(self.config, list(overrides))
            except Exception as e:
                done.append(tell(self.study, pending.pop(t.number), None, one_line(e), None))
                continue
            batch.append((t, overrides))
        if not batch:
            return done
        first = self.job
        self.job += len(batch)
        try:
            returns: Sequence[Any] = self.launcher.launch([o for _, o in batch], initial_job_idx=first)
        except Exception as e:  # the launcher itself failed: every trial of the batch failed with it
            return done + [tell(self.study, pending.pop(t.number), None, one_line(e), None) for t, _ in batch]
        for k, ((t, _), ret) in enumerate(zip(batch, returns)):
            value, error = job_value(ret)
            done.append(tell(self.study, pending.pop(t.number), value, error, first + k))
        return done

    def refit(self, best: Outcome) -> tuple[dict[str, Any] | None, str | None]:
        """The best setting fitted again and scored once on the outer test rows: (its test figure, or None and
        the refit's error)."""
        from hydra.core.utils import JobStatus

        overrides = [*trial_overrides(self.space, best.params), *REFIT_OVERRIDES]
        num = self.job
        self.job += 1
        try:
            ret = self.launcher.launch([overrides], initial_job_idx=num)[0]
        except Exception as e:
            return None, one_line(e)
        result = ret._return_value if ret.status == JobStatus.COMPLETED else None
        error = None if result is not None else one_line(ret._return_value)
        test = dict(result["test"]) if isinstance(result, Mapping) else None
        self.runs.refit_done(num, best, test)
        return test, error


def best_outcome(study: Any) -> Outcome | None:
    """The study's best COMPLETE trial (over every command that added to it), or None."""
    from optuna.trial import TrialState

    complete = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]
    if not complete:
        return None
    b = study.best_trial
    return Outcome(b.number, dict(b.params), "COMPLETE", float(b.value), None, None)


def run_search(
    config: Any, launcher: Any, config_loader: Any, arguments: list[str], options: Mapping[str, Any]
) -> dict[str, Any]:
    """The search of ``hydra/sweeper=optuna`` (the module docstring); returns the summary written to
    ``search.json``."""
    from omegaconf import OmegaConf

    check_split(OmegaConf.to_container(config.split, resolve=True))  # type: ignore[arg-type]
    space = parse_space(options.get("params"), arguments, config_loader)
    sweep_dir = Path(str(config.hydra.sweep.dir))
    sweep_dir.mkdir(parents=True, exist_ok=True)
    OmegaConf.save(config, sweep_dir / "multirun.yaml")
    choice = config.hydra.runtime.choices.get("search")
    s = search_settings(options, space, default_storage(StudyRuns(config, sweep_dir).uri, Path.cwd()), choice)
    study, stale, had = open_study(s)
    search = Search(config, launcher, config_loader, s, space, study)
    search.runs.start(s, space, had)
    search.run_trials()
    best = best_outcome(study)
    test, refit_error = search.refit(best) if best is not None else (None, "no trial completed")
    summary = summary_of(s, study, search.outcomes, best, test, refit_error, stale)
    write_summary(sweep_dir / "search.json", summary)
    print(summary_text(summary), flush=True)
    search.runs.finish(summary["counts"])
    return summary


def summary_of(
    s: SearchSettings,
    study: Any,
    outcomes: list[Outcome],
    best: Outcome | None,
    test: Mapping[str, Any] | None,
    refit_error: str | None,
    stale: list[int],
) -> dict[str, Any]:
    """The search in plain data: the settings, this command's trials, the study's counts, the best, the refit."""
    counts: dict[str, int] = {}
    for t in study.get_trials(deepcopy=False):
        counts[t.state.name] = counts.get(t.state.name, 0) + 1
    return {
        "settings": asdict(s),
        "trials": [asdict(o) for o in outcomes],
        "counts": counts,
        "stale_marked_failed": stale,
        "best": None if best is None else asdict(best),
        "test": None if test is None else dict(test),
        "refit_error": refit_error,
    }


def write_summary(path: Path, summary: Mapping[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(summary, indent=1, default=str) + "\n")
    os.replace(tmp, path)


def summary_text(summary: Mapping[str, Any]) -> str:
    """The lines the search prints: this command's trials, the best on validation, its test figure."""
    s = summary["settings"]
    n = sum(summary["counts"].values())
    lines = [
        f"search: study {s['study_name']} in {s['storage']}: {n} trials "
        f"({', '.join(f'{v} {k}' for k, v in sorted(summary['counts'].items()))}); this command ran "
        f"{len(summary['trials'])} (sampler {s['sampler']}, seed {s['seed']})",
        "  trial  state     validation  setting",
    ]
    for t in summary["trials"]:
        value = f"{t['value']:.4f}" if t["value"] is not None else "-"
        tail = f"  ({t['error']})" if t["error"] else ""
        lines.append(f"  {t['number']:>5}  {t['state']:<8}  {value:>10}  {describe(t['params'])}{tail}")
    best, test = summary["best"], summary["test"]
    if best is None:
        lines.append("no trial completed: nothing to refit")
        return "\n".join(lines)
    lines.append(
        f"best on validation (inner folds of the training rows): trial {best['number']}, "
        f"{best['value']:.4f}: {describe(best['params'])}"
    )
    if test is None:
        lines.append(f"the refit of the best setting failed: {summary['refit_error']}")
    else:
        pct = f"{100 * test['level']:g}%"
        lines.append(
            f"refitted, scored once on the test rows: {test['metric']} {test['value']:.4f} "
            f"[{test['low']:.4f}, {test['high']:.4f}] ({pct} interval: bootstrap of distance blocks)"
        )
    return "\n".join(lines)
