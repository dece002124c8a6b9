"""The Optuna study of a search: its settings checked (:func:`search_settings`), its storage and name, the seeded
sampler (:func:`open_study`), and each trial's end told to the study (:func:`tell`): a trial that raised, or
returned no finite validation value, is FAIL with its error, and the study goes on.

A search scores a trial on the inner validation folds of one outer training set only (:func:`check_split`):
the trial's job returns ``val.<objective>`` (:func:`tcp.experiment.search_trial`), the pooled inner-fold RMSE
over the outer training rows; the outer test rows are scored once, by the refit of the best setting.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tcp.core.errors import ConfigError
from tcp.search.space import Space

SAMPLERS = ("tpe", "random")
DIRECTIONS = ("minimize", "maximize")
ERROR_ATTR = "error"  # the user attribute of a FAIL trial: its error in one line
MAX_ERROR = 500


@dataclass(frozen=True)
class SearchSettings:
    """``hydra.sweeper``'s options, checked, with the storage and the study name decided."""

    n_trials: int
    n_jobs: int
    direction: str
    study_name: str
    storage: str
    sampler: str
    seed: int | None
    n_startup_trials: int
    enqueue: list[dict[str, Any]] = field(default_factory=list)


def check_split(split: Mapping[str, Any]) -> None:
    """A search validates inside one outer training set: ``split.validation_folds >= 2`` and one outer split
    (``split.folds=1``, ``split.repeats=1``); otherwise a :class:`ConfigError` naming the field."""
    v = split.get("validation_folds", 0)
    if not isinstance(v, int) or v < 2:
        raise ConfigError(
            f"split.validation_folds={v}: a search scores each trial on inner validation folds of the training "
            "rows, never on the test rows; expected split.validation_folds >= 2 (e.g. split.validation_folds=3)"
        )
    folds, repeats = split.get("folds", 1), split.get("repeats", 1)
    if folds != 1 or repeats != 1:
        raise ConfigError(
            f"split.folds={folds}, split.repeats={repeats}: a search runs on one outer split (split.folds=1, "
            "split.repeats=1): one best setting chosen over k outer folds would be chosen on rows that other "
            "folds test on; nested per-fold studies are not implemented"
        )


def default_storage(tracking_uri: str | None, launch_dir: Path) -> str:
    """SQLite beside the tracking database (``<dir of mlflow.db>/optuna.db``), or ``<launch dir>/outputs/optuna.db``
    when the tracking store is not a local SQLite file (a server) or tracking is off."""
    from tcp.core.uri import sqlite_path  # deferred: only the default storage reads the tracking URI

    db = sqlite_path(tracking_uri) if tracking_uri else None
    folder = db.resolve().parent if db is not None else (launch_dir / "outputs").resolve()
    folder.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{folder / 'optuna.db'}"


def default_study_name(space: Space, search: str | None) -> str:
    """``<search group choice or 'search'>-<8 hex>``: a digest of the space and of the fixed overrides, so that
    the same command names the same study (and resumes it) and another command another."""
    blob = json.dumps({"space": space.as_text(), "fixed": sorted(space.fixed)}, sort_keys=True)
    return f"{search or 'search'}-{hashlib.sha256(blob.encode()).hexdigest()[:8]}"


def _positive(name: str, value: Any) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ConfigError(f"hydra.sweeper.{name}={value!r}: expected an integer >= 1")
    return value


def search_settings(cfg: Mapping[str, Any], space: Space, storage: str, search: str | None) -> SearchSettings:
    """The sweeper's options checked (``n_trials``, ``n_jobs`` >= 1; ``direction``, ``sampler.name`` among theirs),
    the storage (``storage``: the default one when the option is null) and the study name decided."""
    direction = str(cfg.get("direction", "minimize"))
    if direction not in DIRECTIONS:
        raise ConfigError(f"hydra.sweeper.direction={direction!r}: expected one of {list(DIRECTIONS)}")
    sampler = dict(cfg.get("sampler") or {})
    name = str(sampler.get("name", "tpe"))
    if name not in SAMPLERS:
        raise ConfigError(f"hydra.sweeper.sampler.name={name!r}: expected one of {list(SAMPLERS)}")
    seed = sampler.get("seed")
    if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool)):
        raise ConfigError(f"hydra.sweeper.sampler.seed={seed!r}: expected an integer or null")
    enqueue = [dict(e) for e in (cfg.get("enqueue") or [])]
    for k, e in enumerate(enqueue):
        unknown = sorted(set(e) - set(space.distributions))
        if unknown:
            raise ConfigError(
                f"hydra.sweeper.enqueue[{k}]: {unknown[0]} is not a searched key; the space has "
                f"{', '.join(space.distributions)}"
            )
    return SearchSettings(
        n_trials=_positive("n_trials", cfg.get("n_trials", 10)),
        n_jobs=_positive("n_jobs", cfg.get("n_jobs", 1)),
        direction=direction,
        study_name=str(cfg.get("study_name") or default_study_name(space, search)),
        storage=str(cfg.get("storage") or storage),
        sampler=name,
        seed=seed,
        n_startup_trials=_positive("sampler.n_startup_trials", sampler.get("n_startup_trials", 10)),
        enqueue=enqueue,
    )


def open_study(s: SearchSettings) -> tuple[Any, list[int], int]:
    """The study (created, or loaded to resume it), its sampler seeded, the enqueued settings added once each;
    the numbers of trials an earlier command left RUNNING (killed), now marked FAIL; and how many trials it had.

    The sampler's seed is ``sampler.seed + the number of trials already in the study``: a fresh study is
    reproducible, and a resumed one does not replay the random start-up draws of the trials it already has.
    """
    import optuna
    from optuna.trial import TrialState

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    direction = (
        optuna.study.StudyDirection.MINIMIZE if s.direction == "minimize" else optuna.study.StudyDirection.MAXIMIZE
    )
    study = optuna.create_study(storage=s.storage, study_name=s.study_name, direction=direction, load_if_exists=True)
    stale = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.RUNNING]
    for t in stale:  # one command drives a study at a time: a RUNNING trial is one a killed command left
        study._storage.set_trial_user_attr(t._trial_id, ERROR_ATTR, "left RUNNING by an earlier command")
        study._storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
    had = len(study.get_trials(deepcopy=False))
    seed = None if s.seed is None else s.seed + had
    if s.sampler == "tpe":
        study.sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=s.n_startup_trials)
    else:
        study.sampler = optuna.samplers.RandomSampler(seed=seed)
    for params in s.enqueue:
        study.enqueue_trial(params, skip_if_exists=True)
    return study, [t.number for t in stale], had


@dataclass(frozen=True)
class Outcome:
    """How one trial ended: COMPLETE with its validation value, or FAIL with its error."""

    number: int
    params: dict[str, Any]
    state: str  # COMPLETE | FAIL
    value: float | None
    error: str | None
    job_num: int | None  # the Hydra job that ran it (None: it never started)


def one_line(error: BaseException | str) -> str:
    if isinstance(error, str):
        text = error
    else:
        text = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
    return " ".join(text.split())[:MAX_ERROR]


def job_value(ret: Any) -> tuple[float | None, str | None]:
    """A trial job's validation value, or why it has none: the job raised (its error), or its value is not finite.
    Only ``validation`` of the job's result is read (the outer test rows' figures are the refit's)."""
    from hydra.core.utils import JobStatus

    if ret.status != JobStatus.COMPLETED:
        return None, one_line(ret._return_value)
    result = ret._return_value
    value = result.get("validation") if isinstance(result, Mapping) else None
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        return None, one_line(f"the validation objective is {value!r}, not a finite number")
    return float(value), None


def tell(study: Any, trial: Any, value: float | None, error: str | None, job_num: int | None) -> Outcome:
    """Tell the study how ``trial`` ended: its value (COMPLETE), or FAIL with ``error`` as a user attribute."""
    from optuna.trial import TrialState

    if value is None:
        trial.set_user_attr(ERROR_ATTR, error or "failed")
        study.tell(trial, state=TrialState.FAIL)
        return Outcome(trial.number, dict(trial.params), "FAIL", None, error, job_num)
    study.tell(trial, value)
    return Outcome(trial.number, dict(trial.params), "COMPLETE", value, None, job_num)
