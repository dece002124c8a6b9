"""What two rooms of tcp must spell alike, spelled once: each name here has a writer and at least one reader in
different packages, so a change made here reaches both, and a change made anywhere else is a bug.

* the model file (:mod:`tcp.model.gated` writes and reads it, :mod:`tcp.online.predict` reads it): its format
  name and version, and the keys of its metadata;
* ``predictions.csv`` (the experiment writes it, ``tcp compare`` rescores from it): its columns;
* the objective (the experiment returns it, ``tcp compare`` picks on it, the report names it): its metric key;
* the block bootstrap of every interval (the config schema, :mod:`tcp.model.intervals`, the report and
  ``tcp compare`` for runs that did not log it): its defaults;
* an MLflow run id (``tcp compare`` and ``tcp predict`` tell one from a name or a path): its pattern;
* ``pairing.combine`` (the samples of training, :mod:`tcp.data.dataset`, and of prediction,
  :mod:`tcp.online.predict`): the rule that makes one sample of a frame's two ROIs;
* the split in words and whether a run makes the primary comparison (the experiment's table, ``tcp compare``).

Pure Python and numpy; imports nothing of tcp. This module's source is in the feature, bag-frame and figure
cache keys (:mod:`tcp.core.cachekey`: the combine rule shapes the samples), so a change here rebuilds them.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy.typing as npt

# ---- the model file ---------------------------------------------------------------------------------------------

MODEL_FORMAT_NAME: Final = "tcp.gated_model"
MODEL_FORMAT_VERSION: Final = 1
"""The version of the model file this tcp writes; raise it whenever what a model file holds changes."""
MODEL_READABLE_VERSIONS: Final = (1,)
"""The model file versions this tcp reads. When a later tcp raises :data:`MODEL_FORMAT_VERSION`, the versions it
still reads stay here (with the code that reads them, and their fixture files in ``tests/fixtures/models``)."""

META_STAGES: Final = "stages"  # the four stage configs (tnud, roi, descriptor, motion), plain
META_REGRESSOR: Final = "regressor"  # the regressor's config as the experiment built it
META_TNUD_ENABLED: Final = "tnud_enabled"
META_CALIBRATION: Final = "calibration"  # the camera of the training runs
META_ROBOT: Final = "robot"  # the robot geometry of the training runs
META_FEATURE_NAMES: Final = "feature_names"
META_COMBINE: Final = "combine"  # pairing.combine of the training samples
META_SPEED: Final = "speed_input"  # features.speed=true: the training speed range (tcp.model.speed.SpeedInput)
META_BAG: Final = "bag"  # how the training bags were read (tcp.data.rosbag.shareable_options)
META_PAIRING: Final = (
    "pairing"  # the training pairing (window, combine, min_speed, max_imu_gap): online learning pairs so
)
REQUIRED_META: Final = (META_STAGES, META_TNUD_ENABLED, META_ROBOT, META_COMBINE)
"""The metadata keys a model file must have for ``tcp predict``."""

# ---- predictions.csv -----------------------------------------------------------------------------------------------

PREDICTION_COLUMNS: Final = (
    "repeat",
    "fold",
    "run",
    "frame_id",
    "side",
    "s",
    "speed",
    "y",
    "non_uniform",
    "truth_artifact",
    "terrain",
    "mean",
    "std_y",
    "std_f",
    "pooled_mean",
    "pooled_std_y",
)
"""The columns of every ``predictions.csv`` (one row per out-of-fold prediction), in order: ``mean``, ``std_y``
and ``std_f`` are the run's main model (TNUD-gated, or pooled for ``tnud=none``), ``pooled_*`` the pooled GP's."""
BASELINES: Final = ("constant", "class_constant", "persistence", "reference")
"""The baselines, each a column :func:`baseline_column` after :data:`PREDICTION_COLUMNS` when the run has it."""
Y_REPEAT_COLUMN: Final = "y_repeat"  # the last column, when the data has a repeated measurement of the cost
SCORED_COLUMNS: Final = ("fold", "run", "s", "y", "mean", "pooled_mean")
"""The columns ``tcp compare`` rescores an outer fold from (a subset of :data:`PREDICTION_COLUMNS`)."""


def baseline_column(name: str) -> str:
    """The ``predictions.csv`` column of a baseline's predicted mean: ``constant`` -> ``constant_mean``."""
    return f"{name}_mean"


# ---- the objective ------------------------------------------------------------------------------------------------


def objective_key(tnud_enabled: bool) -> str:
    """The metric a run is judged on: the all-sample RMSE of the TNUD-gated GP (``tnud.all.rmse``), or of the
    pooled GP for a run without TNUD (``pooled.all.rmse``)."""
    return "tnud.all.rmse" if tnud_enabled else "pooled.all.rmse"


# ---- intervals ------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IntervalSettings:
    """The block bootstrap behind every interval: ``block_length`` metres of travelled distance resampled
    within each run, ``replicates`` times, seeded, at ``level``. The defaults are ``intervals``' defaults."""

    block_length: float = 10.0
    replicates: int = 2000
    level: float = 0.95
    seed: int = 0

    def as_dict(self) -> dict[str, Any]:
        """``{"block_length", "replicates", "seed", "level"}``: the keyword arguments of
        :meth:`tcp.model.intervals.BlockBootstrap.from_rows`."""
        return {
            "block_length": self.block_length,
            "replicates": self.replicates,
            "seed": self.seed,
            "level": self.level,
        }


INTERVAL_DEFAULTS: Final = IntervalSettings()

# ---- MLflow run ids ---------------------------------------------------------------------------------------------

RUN_ID: Final = re.compile(r"[0-9a-f]{32}")
"""An MLflow run id: 32 lower-case hex digits."""


def is_run_id(text: str) -> bool:
    """Whether ``text`` is an MLflow run id (the whole of it: :data:`RUN_ID`)."""
    return RUN_ID.fullmatch(text) is not None


# ---- pairing.combine: a frame's two ROIs as samples -----------------------------------------------------------

COMBINES: Final = ("none", "concat", "max")
"""``pairing.combine``: samples per frame: two (left, right), or one from both ROIs' features."""


def combine_rois(X: npt.NDArray[Any], how: str) -> npt.NDArray[Any]:
    """One frame's (or each of F frames') two ROIs as one sample with ``how`` = ``concat`` (left's features, then
    right's) or ``max`` (the larger of the two per feature).

    Parameters
    ----------
    X : (F, 2, d) array
        Per frame, the left and the right ROI's features.
    how : {"concat", "max"}
        ``pairing.combine`` (``none`` keeps the two ROIs apart: nothing to combine).

    Returns
    -------
    (F, 2 d) or (F, d) array
    """
    if how == "concat":
        return X.reshape(X.shape[0], 2 * X.shape[2])
    if how == "max":
        out: npt.NDArray[Any] = X.max(axis=1)
        return out
    raise ValueError(f"pairing.combine={how!r}: only {COMBINES[1:]} combine a frame's two ROIs")


def combined_width(d: int, how: str) -> int:
    """The width of a sample of :func:`combine_rois` from a descriptor of ``d`` features (``d`` with ``none``)."""
    return 2 * d if how == "concat" else d


# ---- the split in words ------------------------------------------------------------------------------------------


def split_text(split: Mapping[str, Any], n_folds: int) -> str:
    """The split in words, for a report: ``split=random, 5 folds x 2 repeats``.

    Parameters
    ----------
    split : mapping
        The ``split`` config (``kind`` and that kind's options: ``repeats``, ``folds``, ``buffer_m``,
        ``lo`` / ``hi`` / ``buffer``); an option not given reads as its default.
    n_folds : int
        The folds made of it, every repeat's (``split.folds_total``).
    """
    kind = split["kind"]
    if kind == "by_speed":
        return f"split=by_speed, band {split['lo']:g}-{split['hi']:g} m/s, buffer {split.get('buffer', 0.0):g} m/s"
    if n_folds == 1:
        return f"split={kind}, one split"
    repeats = int(split.get("repeats", 1))
    k = n_folds // repeats
    folds = "leave one run out" if split.get("folds") == "all" else f"{k} folds"
    buffer = f", buffer {split['buffer_m']:g} m" if kind == "blocked" and split.get("buffer_m") else ""
    return f"split={kind}, {folds}" + (f" x {repeats} repeats" if repeats > 1 else "") + buffer


def is_primary(split_kind: str | None, tnud_enabled: bool) -> bool:
    """Whether a result is the one primary comparison: TNUD-gated against pooled (all samples, RMSE) on a
    ``split=blocked`` split; every other cell of a report is exploratory."""
    return split_kind == "blocked" and bool(tnud_enabled)
