"""Learning while driving (issue 32): the TNUD-gated exact GPs updated one labelled frame at a time.

The label tcp learns from is free: once the wheels have driven over a frame's ROIs, the streaming pairing
(:mod:`tcp.online.pairing`) cuts the vibration window and the motion stage gives the frame's target, as the
offline data set would. :class:`OnlineLearner` adds each labelled frame's rows (:meth:`Predictor.model_inputs`)
to an :class:`~tcp.gp.incremental.IncrementalGP` per regressor of the model -- the pooled one takes every
row, a class's own GP the rows of its TNUD class, as :meth:`tcp.model.gated.GatedModel.fit` splits them --
and the model it predicts with is the same object, so the next frame is predicted with what was learnt.

Three clocks, each documented by its setting in :class:`LearnConfig`:

* **updates**: every labelled frame extends each GP's Cholesky factor (:mod:`tcp.gp.incremental`, O(n^2)); the
  hyperparameters and the standardisation constants stay frozen, so the posterior equals a batch GP on the
  same samples with them;
* **refits**: every ``refit_every`` new rows a GP's hyperparameters and constants are refitted on its samples so
  far, warm-started from the current ones, in a separate process (:class:`Refitter`), and its new factor built
  on a thread; the rows that arrived meanwhile are added to it, then it replaces the old GP in one
  assignment, between two frames. Prediction never waits for a refit;
* **snapshots**: every ``snapshot_every`` labelled frames the model is written (temporary file, then rename)
  as a model file that ``tcp predict`` loads as any other.

The descriptor stays frozen (a trainable CNN is not trained online), and frames taken while the robot stood
or turned in place give no label (the pairing's ``min_speed``, as offline).
"""

from __future__ import annotations

import logging
import multiprocessing
import time
from collections import Counter, deque
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from tcp.core.errors import InputError
from tcp.gp.exact import ExactGPRegressor
from tcp.gp.incremental import IncrementalGP
from tcp.model.gated import CLASSES, POOLED, GatedModel, write_model_file

log = logging.getLogger(__name__)

POLICIES = ("oldest", "redundant")
"""Which sample leaves a GP at its budget (:mod:`tcp.gp.incremental`)."""

STARTS = ("model", "empty")
"""``model``: the GPs start from the loaded model's samples and hyperparameters (prior knowledge); ``empty``:
from its hyperparameters and constants only, with no sample (each prediction is the prior until rows come)."""

_EXACT_CLASS = f"{ExactGPRegressor.__module__}.{ExactGPRegressor.__qualname__}"


@dataclass(frozen=True)
class LearnConfig:
    """How the online learner learns.

    Attributes
    ----------
    budget : int
        Samples (rows) one GP keeps; past it, samples leave by ``policy``.
    policy : {"oldest", "redundant"}
        Which sample leaves: the first in, or the one best explained by the others (largest diagonal of
        ``K^-1``: :mod:`tcp.gp.incremental`).
    start : {"model", "empty"}
        See :data:`STARTS`.
    refit_every : int
        New rows of a GP between two background refits of its hyperparameters (0: never refit), at most.
        Sooner while the GP is small: once its samples have grown by ``refit_growth`` of those its last fit
        saw (and by at least ``min_refit_samples``): early, the hyperparameters lack data most.
    refit_growth : float
        See ``refit_every`` (0.25: a refit each time the samples grow by a quarter, until that is
        ``refit_every`` rows).
    min_refit_samples : int
        A GP is refitted only once it holds this many samples; a class without its own GP in the model gets
        one (fitted from nothing in the background) once this many of its rows have come.
    snapshot_every : int
        Labelled frames between two model snapshots (0: none).
    snapshot : str or None
        The snapshot's model file (rewritten in place, atomically); None: no snapshot.
    """

    budget: int = 2000
    policy: str = "oldest"
    start: str = "model"
    refit_every: int = 250
    refit_growth: float = 0.25
    min_refit_samples: int = 30
    snapshot_every: int = 100
    snapshot: str | None = None

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type == "int" and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0):
                raise InputError("learn config", f"field {f.name!r} must be an integer >= 0, got {v!r}")
        if self.budget < 2:
            raise InputError("learn config", f"field 'budget' must be >= 2, got {self.budget}")
        if self.policy not in POLICIES:
            raise InputError("learn config", f"field 'policy' is {self.policy!r}; allowed: {list(POLICIES)}")
        if self.start not in STARTS:
            raise InputError("learn config", f"field 'start' is {self.start!r}; allowed: {list(STARTS)}")
        g = self.refit_growth
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not 0 < g <= 10:
            raise InputError("learn config", f"field 'refit_growth' must be a number in (0, 10], got {g!r}")
        if self.min_refit_samples < 3:
            raise InputError("learn config", f"field 'min_refit_samples' must be >= 3, got {self.min_refit_samples}")


def refit_state(template: dict, X: np.ndarray, y: np.ndarray, warm: dict | None) -> dict:
    """A regressor like ``template`` (an exact GP's ``get_state()``: its kernel and settings) fitted on
    ``(X, y)``, warm-started from ``warm`` (its ``params``, or None): the fitted regressor's ``get_state()``.
    The background refit's job (it runs in :class:`Refitter`'s process); pure apart from the fit's time."""
    reg = ExactGPRegressor.unfitted_like(template)
    reg.fit(X, y, warm=warm)
    return reg.get_state()


class Refitter:
    """One background process that refits GPs (:func:`refit_state`), one job at a time.

    The process is started (``spawn``: no state of the caller's threads is inherited) on the first job and
    kept; its first job pays its imports. It computes with ``threads`` threads (torch's and the BLAS pools':
    one by default, so that on two cores the refit takes one and prediction keeps the other). ``inline=True``
    fits in the calling thread instead (tests, and a benchmark's deterministic replay)."""

    def __init__(self, inline: bool = False, threads: int = 1):
        self.inline = bool(inline)
        self.threads = int(threads)
        self._pool: ProcessPoolExecutor | None = None

    def submit(self, template: dict, X: np.ndarray, y: np.ndarray, warm: dict | None) -> Future:
        if self.inline:
            done: Future = Future()
            try:
                done.set_result(refit_state(template, X, y, warm))
            except Exception as e:  # the caller sees it as a failed refit
                done.set_exception(e)
            return done
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                1, mp_context=multiprocessing.get_context("spawn"), initializer=_one_thread, initargs=(self.threads,)
            )
        return self._pool.submit(refit_state, template, X, y, warm)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None


def _one_thread(threads: int) -> None:
    """The refit process's initializer: torch's threads and the BLAS pools capped at ``threads``."""
    import torch  # deferred: the refit process's own imports
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(threads)
    threadpool_limits(threads)


@dataclass
class _Refit:
    """One GP's refit in flight: the process's future, then the thread's that builds the new GP."""

    fit: Future
    since: list  # (X, y) rows added to the old GP after the refit's data were taken
    build: Future | None = None
    t_start: float = 0.0


class OnlineLearner:
    """The TNUD-gated GPs of a loaded model, learning from labelled frames.

    Parameters
    ----------
    model : tcp.model.gated.GatedModel
        A loaded model whose regressors are exact GPs; its regressors are replaced by incremental ones
        (:attr:`model` is still this object, so a :class:`~tcp.online.predictor.Predictor` holding it
        predicts with what is learnt).
    config : LearnConfig, optional
    refitter : Refitter, optional
        Default: a background process.

    Raises
    ------
    InputError
        A regressor of the model that is not an exact GP (a sparse GP is not updated online).
    """

    def __init__(self, model: GatedModel, config: LearnConfig | None = None, refitter: Refitter | None = None):
        self.config = config or LearnConfig()
        self.model = model
        self.refitter = refitter or Refitter()
        self._builder = ThreadPoolExecutor(1, thread_name_prefix="tcp-learn-build")
        self._templates: dict[str, dict] = {}
        gps = {}
        for name, reg in model.regressors.items():
            if not isinstance(reg, ExactGPRegressor):
                raise InputError(
                    model.meta.get("source", "model"),
                    f"regressor {name!r} is a {type(reg).__name__}; online learning updates exact GPs only",
                )
            gps[name] = IncrementalGP.from_regressor(
                reg, budget=self.config.budget, policy=self.config.policy, keep_samples=self.config.start == "model"
            )
            self._templates[name] = reg.get_state()
        model.regressors = gps
        self._pending_class: dict[str, list] = {c: [] for c in CLASSES if c not in gps and model.gated}
        self._new_rows: Counter = Counter()
        self._fitted_on: dict[str, int] = {name: gp.n for name, gp in gps.items()}  # samples of the last fit
        self._refits: dict[str, _Refit] = {}
        self.frames = 0  # labelled frames learnt from
        self.rows = 0
        self.refits = 0
        self.refit_failures = 0
        self.snapshots = 0
        self.snapshot_failures = 0
        self.last_refit: dict | None = None
        self.update_seconds: deque[float] = deque(maxlen=1000)  # the last updates' times (memory flat)

    # -- learning ------------------------------------------------------------------------------------

    def observe(self, X, y: float, non_uniform) -> None:
        """Learn one labelled frame: its model input rows ``X`` (k, d) (:meth:`Predictor.model_inputs`, with the
        window speed for a speed-aware model), its target ``y`` (every row's) and the rows' TNUD labels."""
        t0 = time.perf_counter()
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        nu = np.asarray(non_uniform, dtype=bool).reshape(-1)
        yy = np.full(X.shape[0], float(y))
        self._add(POOLED, X, yy)
        if self.model.gated:
            for k, name in enumerate(CLASSES):
                rows = nu == k
                if not rows.any():
                    continue
                if name in self.model.regressors:
                    self._add(name, X[rows], yy[rows])
                else:  # no GP of its own yet: kept for its first fit (and, while that runs, for after it)
                    self._pending_class[name].append((X[rows], yy[rows]))
                    if name in self._refits:
                        self._refits[name].since.append((X[rows], yy[rows]))
        self.frames += 1
        self.rows += X.shape[0]
        self.update_seconds.append(time.perf_counter() - t0)
        self._schedule_refits()
        every = self.config.snapshot_every
        if self.config.snapshot and every and self.frames % every == 0:
            try:
                self.snapshot()
            except OSError as e:  # a full disk or a removed folder must not stop the learning (or the engine)
                self.snapshot_failures += 1
                log.warning("online learner: snapshot to %s failed (%s); learning goes on", self.config.snapshot, e)

    def _add(self, name: str, X: np.ndarray, y: np.ndarray) -> None:
        self.model.regressors[name].add(X, y)
        self._new_rows[name] += X.shape[0]
        n_train = self.model.n_train
        n_train[name] = self.model.regressors[name].n
        refit = self._refits.get(name)
        if refit is not None:
            refit.since.append((X, y))

    def _schedule_refits(self) -> None:
        every = self.config.refit_every
        if not every:
            return
        for name, gp in list(self.model.regressors.items()):
            # early on, a refit each time the samples double (its data are what the hyperparameters lack most);
            # then every refit_every new rows
            grown = int(self.config.refit_growth * self._fitted_on.get(name, 0))
            due = min(every, max(self.config.min_refit_samples, grown))
            if name not in self._refits and self._new_rows[name] >= due and gp.n >= self.config.min_refit_samples:
                state = gp.get_state()
                self._start_refit(name, (state["X_train"], state["y_train"]), warm=state["params"])
        for name, rows in self._pending_class.items():
            n = sum(r[0].shape[0] for r in rows)
            if name not in self._refits and n >= max(self.config.min_refit_samples, self.model.min_class_samples):
                X = np.vstack([r[0] for r in rows])[-self.config.budget :]
                y = np.concatenate([r[1] for r in rows])[-self.config.budget :]
                self._start_refit(name, (X, y), warm=None)

    def _start_refit(self, name: str, data: tuple, warm) -> None:
        template = self._templates.get(name, self._templates[POOLED])
        X, y = data
        self._refits[name] = _Refit(self.refitter.submit(template, X, y, warm), [], t_start=time.perf_counter())
        self._new_rows[name] = 0
        self._fitted_on[name] = X.shape[0]

    def poll(self) -> list[str]:
        """Swap in the GPs whose refit has finished (call between frames, in the thread that predicts): the
        names swapped. A refit that failed is logged and counted; the old GP goes on."""
        swapped = []
        for name, refit in list(self._refits.items()):
            if refit.build is None:
                if not refit.fit.done():
                    continue
                try:
                    state = refit.fit.result()
                except Exception as e:
                    log.warning("online learner: the refit of %r failed (%s); its GP goes on unchanged", name, e)
                    self.refit_failures += 1
                    del self._refits[name]
                    continue
                refit.build = self._builder.submit(self._rebuilt, state)
            if not refit.build.done():
                continue
            gp = refit.build.result()
            for X, y in refit.since:
                gp.add(X, y)
            if name in self._pending_class:
                self._pending_class.pop(name)
                self.model.fallbacks.pop(name, None)
            self.model.regressors[name] = gp
            self.model.n_train[name] = gp.n
            self.refits += 1
            self.last_refit = {"gp": name, "samples": gp.n, "seconds": time.perf_counter() - refit.t_start}
            del self._refits[name]
            swapped.append(name)
        return swapped

    def _rebuilt(self, state: dict) -> IncrementalGP:
        return IncrementalGP.from_state(state, budget=self.config.budget, policy=self.config.policy)

    def wait(self, timeout: float = 600.0) -> None:
        """Block until every refit in flight is swapped in (a benchmark's or a test's barrier)."""
        deadline = time.monotonic() + timeout
        while self._refits:
            self.poll()
            if time.monotonic() > deadline:
                raise TimeoutError(f"refits of {sorted(self._refits)} still running after {timeout} s")
            time.sleep(0.01)

    # -- outputs -------------------------------------------------------------------------------------

    def snapshot(self, path=None) -> Path:
        """Write the model as it is now to ``path`` (default: the config's ``snapshot``), atomically: a model
        file that :meth:`GatedModel.load` and ``tcp predict`` read as any other (exact GPs)."""
        target = path if path is not None else self.config.snapshot
        if target is None:
            raise ValueError("no snapshot path: give one, or set LearnConfig.snapshot")
        path = Path(target)
        m = self.model
        gps = list(m.regressors.items())
        states = {name: (_EXACT_CLASS, gp.get_state()) for name, gp in gps if gp.n > 0}
        if POOLED not in states:
            raise ValueError("the pooled GP holds no sample yet: nothing to snapshot")
        fallbacks = dict(m.fallbacks)  # a class GP with no sample yet (start: empty) predicts with the pooled one
        fallbacks.update(
            {name: "no sample learnt yet; routed to the pooled regressor" for name, gp in gps if gp.n == 0}
        )
        meta = {**m.meta, "online": self.state()}
        write_model_file(path, states, m.min_class_samples, m.n_train, fallbacks, meta, m.descriptor_state)
        self.snapshots += 1
        return path

    def state(self) -> dict:
        """The learning state, plain values (diagnostics, a snapshot's metadata): samples per GP, budget,
        frames and rows learnt, refits done, failed and in flight, the last refit, snapshots written and failed,
        and the update time (median and p95, ms). Safe to call from another thread than the learning one (a
        node's diagnostics): the GPs are read from a copy of the model's mapping."""
        upd = np.asarray(self.update_seconds) * 1e3
        gps = dict(self.model.regressors)  # one C-level copy: a GP added meanwhile does not break the loop
        return {
            "samples": {name: int(gp.n) for name, gp in gps.items()},
            "budget": self.config.budget,
            "policy": self.config.policy,
            "frames": self.frames,
            "rows": self.rows,
            "refits": self.refits,
            "refit_failures": self.refit_failures,
            "refits_running": sorted(self._refits),
            "last_refit": dict(self.last_refit) if self.last_refit else None,
            "snapshots": self.snapshots,
            "snapshot_failures": self.snapshot_failures,
            "update_ms_median": float(np.median(upd)) if upd.size else None,
            "update_ms_p95": float(np.percentile(upd, 95)) if upd.size else None,
        }

    def close(self) -> None:
        """Stop the background process and thread (refits in flight are dropped)."""
        self.refitter.close()
        self._builder.shutdown(wait=False, cancel_futures=True)


def held_out_error(model: GatedModel, X, y, non_uniform, level: float = 0.95) -> dict:
    """The model's error on held-out rows: ``rmse``, ``mae`` and the coverage of its ``level`` predictive
    interval (the fraction of targets inside), with ``n`` the rows."""
    pred = model.predict(X, non_uniform) if model.gated else model.predict_pooled(X)
    y = np.asarray(y, dtype=np.float64)
    err = pred.mean - y
    lo, hi = pred.interval(level)
    return {
        "rmse": float(np.sqrt(np.mean(err**2))),
        "mae": float(np.mean(np.abs(err))),
        "coverage": float(np.mean((y >= lo) & (y <= hi))),
        "n": int(y.size),
    }


def log_learning_curve(points: list[dict], prefix: str = "online") -> None:
    """Log a learning curve to the active MLflow run, as metrics with steps: ``<prefix>_<metric>`` at step
    = samples seen (rows), and ``<prefix>_<metric>_by_time`` at step = driving seconds (rounded down). Each
    point holds ``rows``, ``drive_seconds`` and the metrics of :func:`held_out_error`."""
    import mlflow  # deferred: MLflow's import costs seconds, and only a logged curve needs it

    for p in points:
        for key in ("rmse", "mae", "coverage"):
            if key in p:
                mlflow.log_metric(f"{prefix}_{key}", float(p[key]), step=int(p["rows"]))
                mlflow.log_metric(f"{prefix}_{key}_by_time", float(p[key]), step=int(p["drive_seconds"]))
