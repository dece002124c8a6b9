"""The samples container: one row per sample (per ROI, or per frame with ``pairing.combine``; SPEC §2).

A :class:`Samples` table is what :func:`tcp.data.dataset.build_samples` forms from the per-run stage outputs and
what the experiment splits, labels (TNUD's gates over the stored top CD values) and fits on. For a *trainable*
descriptor it carries the ROI patches with ``X`` all NaN until :meth:`Samples.with_features` (after
:func:`tcp.data.trained.trained_features`) fills it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from tcp.stages.tnud import tnud_labels

SIDES = ("left", "right")


ROW_ARRAYS = ("X", "y", "run", "frame_id", "side", "s", "top_cd", "roi_pixels", "truth_artifact", "truth_terrain")
"""The per-row arrays every :class:`Samples` holds (the optional ones, ``t`` ... ``patches``, apart)."""


@dataclass
class Samples:
    """One row per sample (per ROI, or per frame with ``pairing.combine``)."""

    X: np.ndarray  # (n, d) float64
    y: np.ndarray  # (n,) float64
    run: np.ndarray  # (n,) object
    frame_id: np.ndarray  # (n,) int64
    side: np.ndarray  # (n,) int64: 0 left, 1 right, -1 both (combined)
    s: np.ndarray  # (n,) float64 path distance of the frame
    top_cd: np.ndarray  # (n, 2, K) float32: the frame's TNUD top values (both ROIs)
    roi_pixels: np.ndarray  # (n, 2) int64
    truth_artifact: np.ndarray  # (n,) bool (False where unknown)
    truth_terrain: np.ndarray  # (n,) object ("" where unknown)
    has_truth: bool
    feature_names: list
    report: dict = field(default_factory=dict)
    # trainable descriptor only: the ROI patches, (n, h, w[, 3]) uint8 per ROI, or (n, 2, h, w[, 3]) per frame
    # (pairing.combine=concat|max); X is all NaN until :meth:`with_features` fills it
    patches: np.ndarray | None = None
    t: np.ndarray | None = None  # (n,) float64 frame time (s, the run's IMU clock); NaN where unknown
    t_window_end: np.ndarray | None = None  # (n,) float64 time of the motion window's last IMU sample (s)
    # (n,) float64 mean speed over the motion window (m/s, from odometry: tcp.data.pairing.window_speed);
    # NaN where unknown. Beside the target, never a label; a model input only with features.speed
    speed: np.ndarray | None = None
    # (n,) float64 the motion stage on the second accelerometer draw (truth/imu_repeat.csv) over the same
    # window samples; NaN for a run without one
    y_repeat: np.ndarray | None = None
    # (n, k) float64 what the simulator put under the wheels (tcp.data.truth.truth_features), or None when a
    # run of the data set has no trajectory truth; its column names in truth_feature_names
    truth_X: np.ndarray | None = None
    truth_feature_names: list = field(default_factory=list)

    def __post_init__(self):
        n = len(self)
        for name in ("t", "t_window_end", "y_repeat", "speed"):
            if getattr(self, name) is None:
                setattr(self, name, np.full(n, np.nan))

    def __len__(self):
        return int(self.y.shape[0])

    @property
    def group(self) -> np.ndarray:
        """Frame key per sample: both ROIs of a frame share it and always fall in the same split."""
        return np.array([f"{r}/{f}" for r, f in zip(self.run, self.frame_id)], dtype=object)

    def labels(self, tnud_stage) -> np.ndarray:
        """(n,) bool non-uniform per sample from the stored top CD values (exact at any gate)."""
        if not tnud_stage.enabled:
            return np.zeros(len(self), dtype=bool)
        return self.labels_at(tnud_stage.cd_gate, tnud_stage.pixel_gate, tnud_stage.scope)

    def labels_at(self, cd_gate, pixel_gate, scope="frame") -> np.ndarray:
        """(n,) bool non-uniform per sample at these gates (a combined sample: either ROI non-uniform)."""

        lab = tnud_labels(self.top_cd, self.roi_pixels, cd_gate, pixel_gate, scope)
        side = np.where(self.side < 0, 0, self.side)
        per_sample = lab[np.arange(len(self)), side]
        return np.where(self.side < 0, lab.any(axis=1), per_sample)

    def take(self, idx) -> "Samples":
        idx = np.asarray(idx)
        arrays = {k: getattr(self, k)[idx] for k in ROW_ARRAYS}
        patches = None if self.patches is None else self.patches[idx]
        truth_X = None if self.truth_X is None else self.truth_X[idx]
        t, t_window_end, y_repeat, speed = self.t, self.t_window_end, self.y_repeat, self.speed
        assert (
            t is not None and t_window_end is not None and y_repeat is not None and speed is not None
        )  # __post_init__
        return Samples(
            **arrays,
            has_truth=self.has_truth,
            feature_names=self.feature_names,
            report=self.report,
            patches=patches,
            t=t[idx],
            t_window_end=t_window_end[idx],
            y_repeat=y_repeat[idx],
            speed=speed[idx],
            truth_X=truth_X,
            truth_feature_names=list(self.truth_feature_names),
        )

    def with_features(self, X, feature_names=None) -> "Samples":
        """A copy with the features ``X`` (n, d) (of a fitted trainable descriptor); the patches are kept."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[0] != len(self):
            raise ValueError(f"features must have shape ({len(self)}, d) to match the samples, got shape {X.shape}")
        return dataclasses.replace(
            self, X=X, feature_names=list(feature_names if feature_names is not None else self.feature_names)
        )


def combined_names(names, combine) -> list:
    """Feature names of a sample: the descriptor's, or both sides' with ``pairing.combine=concat``."""
    return [f"{s}.{n}" for s in SIDES for n in names] if combine == "concat" else list(names)
