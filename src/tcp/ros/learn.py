"""The ROS 1 node's learning side (``~learn:=true``, issue 32): the engine's learner built from the node's
parameters, its state as the values of a ``diagnostic_msgs/DiagnosticStatus``, and the end of the learning at
shutdown. No ROS here: :mod:`tcp.ros.node` subscribes the IMU topic and turns these values into messages.

What the node learns from: the frames it computes, labelled by the streaming pairing
(:mod:`tcp.online.learning`) once the wheels have driven over their ROIs, from the IMU
(``~imu_topic``, :func:`tcp.ros.convert.imu_vertical`) and the odometry. ``nav_msgs/Odometry`` carries no
path distance, so the pairing's is accumulated from the poses (the straight line between two samples, as
:func:`tcp.data.runlog.path_distance` computes it from a run log's poses). A frame the engine dropped is not
learnt from, nor a frame taken while the robot stood still (the model's pairing ``min_speed``). A frame is
learnt between two computed frames once its label is decided; the frames still waiting when the node stops
are decided as the offline pairing decides them at a log's end, learnt, and the last snapshot written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tcp.core.errors import InputError
from tcp.model.gated import CLASSES, POOLED
from tcp.online.learning import EngineLearning, validation_rows
from tcp.online.pairing import REASONS
from tcp.online.predictor import Predictor
from tcp.ros.params import NodeParams

GPS = (POOLED, *CLASSES)
"""The GPs whose samples the diagnostics list (a class without a GP of its own yet: an empty value)."""


def build_learning(predictor: Predictor, params: NodeParams) -> EngineLearning:
    """The engine's learning side from the node's parameters (:meth:`NodeParams.learn_config`, ``~imu_rate``,
    ``~validation``, ``~eval_every``). A held-out run's rows are formed here, once (its image stages run).

    Raises
    ------
    InputError
        ``~snapshot`` that is a folder, or whose folder cannot be made; ``~validation`` that is not a run log giving samples;
        a model whose regressors are not exact GPs.
    """
    config = params.learn_config()
    if config.snapshot is not None:
        target = Path(config.snapshot).absolute()
        if target.is_dir():
            raise InputError("~snapshot", f"{target} is a folder; expected the path of a model file (online.npz)")
        try:
            target.parent.mkdir(parents=True, exist_ok=True)  # the snapshot would make it; fail now, not later
        except OSError as e:
            raise InputError("~snapshot", f"{target}: cannot make its folder {target.parent} ({e})") from None
    validation = None
    if params.validation:
        try:
            validation = validation_rows(predictor, Path(params.validation).expanduser())
        except InputError as e:
            raise InputError("~validation", str(e)) from None
    return EngineLearning(
        predictor, config, imu_rate=params.imu_rate, validation=validation, eval_every=params.eval_every
    )


def _text(value, fmt: str = "") -> str:
    """A diagnostic value: ``""`` for none, a float with ``fmt``."""
    if value is None:
        return ""
    return format(value, fmt) if fmt and isinstance(value, float) else str(value)


def learning_values(state: dict[str, Any]) -> dict[str, str]:
    """The ``diagnostic_msgs/KeyValue`` pairs of a learning state (:meth:`EngineLearning.state`), in a fixed
    set of keys whatever the state (an unknown value is ``""``)."""
    samples = state["samples"]
    last = state["last_refit"] or {}
    held = state["held_out"] or {}
    values: dict[str, Any] = {f"samples {name}": samples.get(name) for name in GPS}
    values.update(
        {
            "budget": state["budget"],
            "policy": state["policy"],
            "frames learnt": state["frames"],
            "rows learnt": state["rows"],
            **{f"not learnt {k}": v for k, v in {"frame_dropped": 0, **state["not_learnt"]}.items()},
            "refits": state["refits"],
            "refit failures": state["refit_failures"],
            "refits running": " ".join(state["refits_running"]),
            "last refit gp": last.get("gp"),
            "last refit samples": last.get("samples"),
            "last refit seconds": _text(last.get("seconds"), ".3f"),
            "snapshots": state["snapshots"],
            "snapshot failures": state["snapshot_failures"],
            "update median ms": _text(state["update_ms_median"], ".3f"),
            "update p95 ms": _text(state["update_ms_p95"], ".3f"),
            "pairing waiting": state["pairing_waiting"],
            **{f"pairing skipped {r}": state["pairing_skipped"].get(r, 0) for r in REASONS},
            "drive seconds": _text(state["drive_seconds"], ".3f"),
            "held-out rmse": _text(held.get("rmse"), ".6f"),
            "held-out mae": _text(held.get("mae"), ".6f"),
            "held-out coverage": _text(held.get("coverage"), ".4f"),
            "held-out rows": held.get("n"),
            "held-out at frames": held.get("frames"),
        }
    )
    return {k: _text(v) for k, v in values.items()}


def learning_warns(state: dict[str, Any]) -> bool:
    """Whether the learning status is a warning: a refit or a snapshot has failed (the GP, or the file on disk,
    went on with what it had)."""
    return bool(state["refit_failures"] or state["snapshot_failures"])


def learning_summary(state: dict[str, Any]) -> str:
    """One line: frames and rows learnt, the pooled GP's samples against the budget, refits, snapshots and the
    held-out error when there is one."""
    text = (
        f"{state['frames']} frames learnt ({state['rows']} rows), {state['samples'].get(POOLED, 0)}/"
        f"{state['budget']} pooled samples, {state['refits']} refits ({state['refit_failures']} failed), "
        f"{state['snapshots']} snapshots"
    )
    held = state["held_out"]
    if held:
        text += f", held-out rmse {held['rmse']:.4f} coverage {held['coverage']:.3f}"
    return text


def conclude(learning: EngineLearning, stopped: bool, now: float | None, rospy) -> None:
    """The end of the node's learning: the frames still waiting decided and learnt (when the engine's worker has
    ``stopped``: else nothing is learnt from this thread), the last snapshot written (``~snapshot``), the
    learner closed (its refit process stopped), and its state logged through ``rospy``'s ``loginfo`` /
    ``logwarn``."""
    if stopped:
        learning.finish()
        learning.learn()
        if learning.learner.config.snapshot:
            try:
                path = learning.learner.snapshot()
                rospy.loginfo("tcp ros: the learnt model written to %s", path)
            except OSError as e:
                rospy.logwarn(f"tcp ros: the last snapshot failed: {e}")
    else:
        rospy.logwarn("tcp ros: the engine's worker did not stop in time: no last learning step, no last snapshot")
    learning.close()
    rospy.loginfo("tcp ros: learning: %s", learning_summary(learning.state(now)))
