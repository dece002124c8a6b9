"""The streaming engine's learning side (``learn=true``, issue 32): streaming pairing feeding the online learner.

:class:`EngineLearning` is what :class:`~tcp.online.stream.StreamEngine` holds when it learns. The engine
hands it every odometry and IMU sample as it accepts them (under its lock), and every frame twice: at
submission (its stamp, so the pairing sees frames in stamp order, :meth:`frame_submitted`) and once computed
(its staged features, :meth:`frame_computed`; or :meth:`frame_dropped`). Between frames, in the thread that
predicts, :meth:`learn` takes the frames whose label the pairing has decided, adds their model input rows
(:meth:`~tcp.online.predictor.Predictor.model_inputs`, with the window's speed for a speed-aware model) to
the :class:`~tcp.online.learner.OnlineLearner`, and swaps in finished refits. A frame dropped by the engine
(queue full, no odometry ...) is never learnt from (counted ``frame_dropped``); a frame labelled before it
is computed (a replay fed faster than it is computed) is learnt once computed.

The path distance the pairing needs is the odometry's: given with each sample where the odometry has it
(wheel odometry integrates ``|v|``, :func:`tcp.data.runlog.integrate_wheel_odometry`), else accumulated from
the poses as :func:`tcp.data.runlog.path_distance` does.
"""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from tcp.core import contracts
from tcp.core.errors import InputError
from tcp.core.schema import PairingConfig
from tcp.model.speed import append_speed
from tcp.online.learner import LearnConfig, OnlineLearner, Refitter, held_out_error
from tcp.online.pairing import PoseDistance, StreamPairer
from tcp.online.predictor import Predictor, model_stage


@dataclass
class _Slot:
    """A submitted frame's place in the pairing: its rows once computed, or dropped."""

    rows: tuple | None = None  # (X (k, d) without the speed, non_uniform (k,))
    dropped: bool = False


def model_pairing(meta: dict) -> dict:
    """The pairing the model was trained with (its metadata's ``pairing``; a model written before it was
    recorded: the defaults of :class:`tcp.core.schema.PairingConfig`)."""
    defaults = {k: getattr(PairingConfig(), k) for k in ("window", "min_speed", "max_imu_gap")}
    return {**defaults, **dict(meta.get(contracts.META_PAIRING) or {})}


def validation_rows(predictor: Predictor, run_path) -> tuple:
    """A held-out run's model input rows, targets and TNUD labels, as the model's experiment forms them
    (:func:`tcp.data.dataset.build_samples` with the model's stages and pairing; the window speed appended for
    a speed-aware model): ``(X, y, non_uniform)``. Its image stages run once (their outputs are cached)."""
    from tcp.data.dataset import build_samples  # deferred: only a learning engine given a validation run

    meta = predictor.model.meta
    stages = {**predictor.stages, "motion": model_stage(meta, "motion", predictor.source)}
    pairing = {**model_pairing(meta), "combine": predictor.combine}
    samples = build_samples([run_path], stages, dict(meta[contracts.META_STAGES]), pairing, workers=1, progress=False)
    if len(samples) == 0:
        raise InputError(run_path, "the validation run gives no labelled sample (see its pairing's skip counts)")
    X = samples.X if predictor.speed_input is None else append_speed(samples.X, samples.speed)
    nu = samples.labels(predictor.stages["tnud"]) if predictor.tnud_enabled else np.zeros(len(samples), bool)
    return X, samples.y, nu


class EngineLearning:
    """Streaming pairing and the online learner, as the engine drives them.

    Parameters
    ----------
    predictor : tcp.online.predictor.Predictor
        The engine's; its model is the one learnt (:class:`OnlineLearner`).
    config : LearnConfig, optional
    imu_rate : float
        The IMU's nominal rate (Hz): the motion stage's sampling rate (the offline pairing takes the run's
        median; the default peak-to-peak target does not read it).
    refitter : Refitter, optional
    validation : tuple, optional
        ``(X, y, non_uniform)`` of a held-out run (:func:`validation_rows`): its error (:func:`held_out_error`)
        is measured every ``eval_every`` frames learnt, and kept as the learning curve (:attr:`curve`).
    eval_every : int
    """

    def __init__(
        self,
        predictor: Predictor,
        config: LearnConfig | None = None,
        imu_rate: float = 100.0,
        refitter=None,
        validation=None,
        eval_every: int = 20,
    ):
        meta = predictor.model.meta
        self.predictor = predictor
        self.learner = OnlineLearner(predictor.model, config, refitter or Refitter())
        pairing = model_pairing(meta)
        stages = {"roi": predictor.stages["roi"], "motion": model_stage(meta, "motion", predictor.source)}
        self._new_pairer = lambda: StreamPairer.from_stages(
            stages, pairing, predictor.calibration, predictor.robot, imu_rate
        )
        self.pairer = self._new_pairer()
        self.counts: Counter = Counter()
        self._lock = threading.Lock()
        self._distance = PoseDistance()  # the path distance where the odometry gives none
        self._ready: list = []  # frames labelled by the pairing, not learnt yet
        self._finished = False
        self.t_first: float | None = None
        self.t_last: float | None = None  # the stamp of the last frame learnt
        self.validation = validation
        self.eval_every = int(eval_every)
        self.curve: list[dict] = []  # rows, frames, drive_seconds and held_out_error's fields, per evaluation

    # -- from the engine ------------------------------------------------------------------------------

    def odometry(self, t: float, z: float, x: float, s: float | None = None) -> None:
        """One odometry sample accepted by the engine (under its lock)."""
        from_poses = self._distance.update(z, x)  # as tcp.data.runlog.path_distance sums it
        if s is None:
            s = from_poses
        with self._lock:
            self._ready += self.pairer.add_odometry(t, float(s))

    def imu(self, t: float, az: float) -> None:
        """One IMU sample accepted by the engine."""
        with self._lock:
            self._ready += self.pairer.add_imu(t, az)

    def frame_submitted(self, stamp: float, frame_id) -> _Slot:
        """A frame accepted by the engine: its slot, filled by :meth:`frame_computed`."""
        slot = _Slot()
        with self._lock:
            self._ready += self.pairer.add_frame(stamp, frame_id, slot)
        if self.t_first is None:
            self.t_first = stamp
        return slot

    def frame_computed(self, slot: _Slot, staged) -> None:
        slot.rows = self.predictor.model_inputs(staged)

    @staticmethod
    def frame_dropped(slot: _Slot) -> None:
        slot.dropped = True

    def reset(self) -> None:
        """The engine's clock jumped back (:meth:`StreamEngine.reset`): a new pairing; what was learnt stays."""
        with self._lock:
            self.pairer = self._new_pairer()
            self._distance = PoseDistance()
            self._ready = []
            self._finished = False

    def finish(self) -> None:
        """The stream ended: decide the frames still waiting as the offline pairing does at a log's end."""
        with self._lock:
            if not self._finished:
                self._ready += self.pairer.finish()
                self._finished = True

    # -- in the predicting thread -----------------------------------------------------------------------

    def learn(self) -> int:
        """Learn from every frame labelled since the last call, and swap in finished refits: the frames learnt."""
        with self._lock:
            ready, self._ready = self._ready, []
        learnt = 0
        later = []
        for item in ready:
            slot = item.payload
            if slot.dropped:
                self.counts["frame_dropped"] += 1
            elif slot.rows is None:  # still queued or computing: learnt once computed
                later.append(item)
            else:
                X, nu = slot.rows
                if self.predictor.speed_input is not None:
                    X = append_speed(X, item.speed)
                self.learner.observe(X, item.y, nu)
                self.t_last = item.t
                learnt += 1
                if self.validation is not None and self.learner.frames % self.eval_every == 0:
                    self._evaluate()
        if later:
            with self._lock:
                self._ready = later + self._ready
        self.learner.poll()
        return learnt

    def _evaluate(self) -> None:
        point = held_out_error(self.predictor.model, *self.validation)
        drive = None if self.t_first is None or self.t_last is None else float(self.t_last - self.t_first)
        self.curve.append({"rows": self.learner.rows, "frames": self.learner.frames, "drive_seconds": drive, **point})

    def state(self, now: float | None = None) -> dict[str, Any]:
        """The learning state (:meth:`OnlineLearner.state`) with the pairing's counts and the driving time."""
        with self._lock:
            skipped = dict(self.pairer.skipped)
            waiting = int(self.pairer.waiting)
        out = self.learner.state()
        out.update(
            pairing_skipped=skipped,
            pairing_waiting=waiting,
            not_learnt=dict(self.counts),
            drive_seconds=None if (now is None or self.t_first is None) else float(now - self.t_first),
            held_out=dict(self.curve[-1]) if self.curve else None,
        )
        return out

    def close(self) -> None:
        self.learner.close()
