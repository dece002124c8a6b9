"""What online prediction makes of its input: per-frame results, skipped frames, a whole path's prediction.

:class:`FramePrediction` is one frame's costs per ROI (left, right); :meth:`FramePrediction.rows` gives the
rows of ``tcp predict``'s CSV (:data:`CSV_COLUMNS`, one per ROI) and :meth:`FramePrediction.to_dict` its JSON
entry. :class:`Skipped` is a frame of a folder, run log or bag that was not predicted, with its reason, and
:class:`PathPrediction` gathers both for one input (:meth:`tcp.online.predict.Predictor.predict_path`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from tcp.data.runlog import RunLog

SIDES = ("left", "right")
CSV_COLUMNS = (
    "source",
    "frame_id",
    "t",
    "side",
    "non_uniform",
    "mean",
    "std",
    "std_f",
    "q05",
    "q95",
    "z",
    "x",
    "heading",
    "speed",
    "speed_extrapolation",
)
"""The columns of ``tcp predict``'s CSV, one row per ROI (:meth:`FramePrediction.rows`); ``speed`` (m/s) and
``speed_extrapolation`` are empty for a speed-blind model."""


@dataclass
class FramePrediction:
    """The prediction for one frame: per ROI (left, right) arrays of shape (2,).

    Attributes
    ----------
    source : str
        The image file (or ``"image"`` for an array).
    frame_id : int or None
        The run log's frame id; None outside a run log.
    non_uniform : (2,) bool
        TNUD label per ROI (``stage.label``; with ``tnud.scope=frame`` both carry the frame's label).
    mean, std, std_f, q05, q95 : (2,) float64
        Predicted cost (target units, g for the default motion stage): mean, std of y (with noise),
        std of the latent f, 5% and 95% quantiles. With ``pairing.combine=concat|max`` the model makes
        one prediction per frame; both ROIs then carry it (``per_frame`` is True).
    polygons : (2, 4, 2) float64
        ROI trapezoid corners (u, v) in the image: near-left, near-right, far-right, far-left.
    t : float or None
        Frame time (run logs).
    pose : (3,) float64 or None
        Odometry pose (z, x, heading) at the frame time (run logs), world frame of SPEC §1.
    speed : float or None
        The planned speed (m/s) the cost is predicted at; None for a speed-blind model.
    speed_extrapolation : bool or None
        Whether ``speed`` lies outside the speeds the model was trained on (still predicted); None for a
        speed-blind model.
    """

    source: str
    frame_id: int | None
    non_uniform: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    std_f: np.ndarray
    q05: np.ndarray
    q95: np.ndarray
    polygons: np.ndarray
    per_frame: bool = False
    t: float | None = None
    pose: np.ndarray | None = None
    speed: float | None = None
    speed_extrapolation: bool | None = None

    def rows(self) -> list[dict]:
        """One flat dict per ROI (the CSV rows)."""
        out = []
        for k, side in enumerate(SIDES):
            row = {
                "source": self.source,
                "frame_id": "" if self.frame_id is None else int(self.frame_id),
                "t": "" if self.t is None else float(self.t),
                "side": side,
                "non_uniform": bool(self.non_uniform[k]),
                "mean": float(self.mean[k]),
                "std": float(self.std[k]),
                "std_f": float(self.std_f[k]),
                "q05": float(self.q05[k]),
                "q95": float(self.q95[k]),
            }
            pose = [""] * 3 if self.pose is None else [float(v) for v in self.pose]
            row.update(zip(("z", "x", "heading"), pose))
            row["speed"] = "" if self.speed is None else float(self.speed)
            row["speed_extrapolation"] = "" if self.speed_extrapolation is None else bool(self.speed_extrapolation)
            out.append(row)
        return out

    def to_dict(self) -> dict:
        """JSON-ready: the frame's fields plus one entry per ROI with its polygon."""
        rois = []
        for k, side in enumerate(SIDES):
            rois.append(
                {
                    "side": side,
                    "non_uniform": bool(self.non_uniform[k]),
                    "mean": float(self.mean[k]),
                    "std": float(self.std[k]),
                    "std_f": float(self.std_f[k]),
                    "q05": float(self.q05[k]),
                    "q95": float(self.q95[k]),
                    "polygon": np.asarray(self.polygons[k]).tolist(),
                }
            )
        return {
            "source": self.source,
            "frame_id": self.frame_id,
            "t": self.t,
            "pose": None if self.pose is None else dict(zip(("z", "x", "heading"), map(float, self.pose))),
            "per_frame": self.per_frame,
            "speed": self.speed,
            "speed_extrapolation": None if self.speed_extrapolation is None else bool(self.speed_extrapolation),
            "rois": rois,
        }


@dataclass(frozen=True)
class Skipped:
    """A frame that was not predicted, and why (``unreadable``, ``size_mismatch``, ``roi_outside_image``)."""

    source: str
    frame_id: int | None
    reason: str
    detail: str = ""


@dataclass
class PathPrediction:
    """Everything :meth:`Predictor.predict_path` made of one input."""

    input: str
    kind: str  # "image" | "folder" | "runlog" | "rosbag"
    frames: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    run: "RunLog | None" = None  # the run log, of a run log or a ROS bag

    @property
    def skip_counts(self) -> dict:
        return dict(Counter(s.reason for s in self.skipped))

    def summary(self) -> str:
        text = f"{self.input}: {len(self.frames)} frame(s) predicted"
        if self.skipped:
            text += f", {len(self.skipped)} skipped {self.skip_counts}"
        return text
