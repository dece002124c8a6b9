"""Online prediction: the traversability cost of the terrain ahead from new images (issue 7).

A :class:`Predictor` rebuilds, from a trained ``model.npz``, exactly the stages training ran (the stage
configs saved in the model) and runs them through the same per-frame function
(:func:`tcp.data.perframe.process_image`: ROI extraction -> TNUD -> descriptor), then the TNUD-gated
regressor. One code path: an image of the training run gets the prediction the model gave its features.

Example
-------
>>> from tcp.online.predict import Predictor
>>> predictor = Predictor.load("outputs/runs/latest/model.npz")      # or "runs:/<run id>/model.npz"
>>> frame = predictor(image_rgb)                                      # (1080, 1920, 3) uint8 RGB
>>> frame.mean, frame.std, frame.q05, frame.q95                       # per ROI (left, right), in g
>>> frame.non_uniform, frame.polygons                                 # TNUD label per ROI, ROI corners

``predictor.predict_path(path)`` takes an image, a folder of images, a run-log folder (one with
``run.yaml``) or a ROS bag (a ROS 1 ``.bag`` file or a ROS 2 bag folder, read by
:func:`tcp.data.rosbag.read_rosbag` with ``predictor.bag``: the model's training ``data.bag`` options,
``Predictor.load(..., bag=...)`` over them) and returns a
:class:`PathPrediction` (frames, plus the skipped ones with their reasons). A run log or bag is predicted
with its own camera calibration and robot geometry, and each frame carries its time and odometry pose.
The command ``tcp predict --model FILE INPUT [--out predictions.csv|.json] [--overlay DIR] [--costmap DIR]``
wraps it (:func:`main`).

Model references (:func:`resolve_model`): a file path; an MLflow artifact URI (``runs:/<run id>/model.npz``,
``models:/...``, ``mlflow-artifacts:/...``), downloaded with ``mlflow.artifacts.download_artifacts`` from
``--tracking-uri`` / ``$MLFLOW_TRACKING_URI`` / ``sqlite:///<CWD>/outputs/mlflow.db``; or a bare run id
(32 hex digits), read as ``runs:/<id>/model.npz``. The MLflow pyfunc model a run logs (``runs:/<id>/model``,
:mod:`tcp.online.serving`) carries the same file, so it is a model reference too.

Speed (issue 17): a model trained with ``features.speed=true`` takes the planned speed (m/s) as its last
input column (:mod:`tcp.model.speed`): ``predictor(image, speed=0.4)``, ``predictor.predict_path(path,
speed=0.4)``, ``tcp predict --speed 0.4``. Asked without a speed it raises an InputError naming the option;
a speed outside the speeds it was trained on is still predicted, with ``speed_extrapolation`` True in the
result (:class:`FramePrediction`, the CSV and JSON). A speed-blind model (``features.speed=false``, or a
model of a tcp before issue 17) given a speed refuses it rather than ignore it: it would answer the same
cost at every speed, which a planner asking "how rough at 0.4 m/s?" must not mistake for an answer.

Quantiles: ``q05``/``q95`` are the regressor's own when its :class:`~tcp.stages.regressor.Prediction`
carries them (exact ones, e.g. under a log target transform), else ``mean -+ 1.645 std`` (Gaussian).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

import tcp
from tcp.core import contracts, plugins
from tcp.data import runlog  # runlog.read_image looked up at call time (tests spy on it)
from tcp.data.perframe import process_image
from tcp.data.rosbag.config import LOCAL_OPTIONS, RosbagConfig, shareable_options
from tcp.data.rosbag.reader import read_rosbag
from tcp.data.runlog import read_runlog
from tcp.data.sources import is_bag
from tcp.core.errors import ConfigError, FrameError, InputError, TcpError
from tcp.core.io import atomic_path
from tcp.model.speed import SPEED_FEATURE, SpeedInput, append_speed, check_speed
from tcp.online import costmap
from tcp.online.costmap import COLORMAP
from tcp.core.plugins import KINDS
from tcp.robot.camera import Calibration
from tcp.robot.geometry import RobotGeometry
from tcp.core.uri import fetch_artifact

Z95 = 1.6448536269514722
"""Standard normal 95% quantile: the Gaussian q05/q95 are mean -+ Z95 * std."""
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
REQUIRED_META = contracts.REQUIRED_META
SIDES = ("left", "right")


# ---- results ---------------------------------------------------------------------------------------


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
            row = {"source": self.source, "frame_id": "" if self.frame_id is None else int(self.frame_id),
                   "t": "" if self.t is None else float(self.t), "side": side,
                   "non_uniform": bool(self.non_uniform[k]), "mean": float(self.mean[k]), "std": float(self.std[k]),
                   "std_f": float(self.std_f[k]), "q05": float(self.q05[k]), "q95": float(self.q95[k])}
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
            rois.append({"side": side, "non_uniform": bool(self.non_uniform[k]), "mean": float(self.mean[k]),
                         "std": float(self.std[k]), "std_f": float(self.std_f[k]), "q05": float(self.q05[k]),
                         "q95": float(self.q95[k]), "polygon": np.asarray(self.polygons[k]).tolist()})
        return {"source": self.source, "frame_id": self.frame_id, "t": self.t,
                "pose": None if self.pose is None else dict(zip(("z", "x", "heading"), map(float, self.pose))),
                "per_frame": self.per_frame, "speed": self.speed,
                "speed_extrapolation": None if self.speed_extrapolation is None else bool(self.speed_extrapolation),
                "rois": rois}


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
    run: object = None  # tcp.data.runlog.RunLog for a run log or a ROS bag

    @property
    def skip_counts(self) -> dict:
        return dict(Counter(s.reason for s in self.skipped))

    def summary(self) -> str:
        text = f"{self.input}: {len(self.frames)} frame(s) predicted"
        if self.skipped:
            text += f", {len(self.skipped)} skipped {self.skip_counts}"
        return text


# ---- model references ------------------------------------------------------------------------------

def resolve_model(ref, tracking_uri: str | None = None) -> Path:
    """A local ``model.npz`` for a file path, an MLflow artifact URI or a bare MLflow run id.

    Raises
    ------
    InputError
        Naming the reference and what was expected, when it is none of these or cannot be fetched.
    """
    ref_s = str(ref)
    path = Path(ref_s).expanduser()
    if path.is_file():
        return path
    if path.is_dir() and _model_in(path) is not None:
        return _model_in(path)
    uri = None
    if "://" in ref_s or ref_s.startswith(("runs:/", "models:/", "mlflow-artifacts:/")):
        uri = ref_s
    elif contracts.is_run_id(ref_s):
        uri = f"runs:/{ref_s}/model.npz"
    if uri is None:
        raise InputError(ref_s, "no such model file; expected a model.npz written by `tcp train`, an MLflow run id "
                                "(32 hex digits) or an artifact URI such as runs:/<run id>/model.npz")
    if re.fullmatch(r"runs:/[^/]+/?", uri):
        uri = uri.rstrip("/") + "/model.npz"
    local = fetch_artifact(uri, tracking_uri)
    if local.is_dir():
        local = _model_in(local) or local / "model.npz"
    if not local.is_file():
        raise InputError(uri, f"the artifact has no model.npz (downloaded to {local.parent})")
    return local


def _model_in(folder: Path) -> Path | None:
    """The model.npz of a run's output folder, or of an MLflow pyfunc model folder (``artifacts/model.npz``)."""
    return next((p for p in (folder / "model.npz", folder / "artifacts" / "model.npz") if p.is_file()), None)


def read_model_document(path) -> dict:
    """The JSON document of a ``model.npz`` (format, tcp version, ...), checked before anything is built."""
    from tcp.model.gated import _META_KEY, format_version  # deferred: tcp.model.gated imports torch and GPyTorch

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            if _META_KEY not in z.files:
                raise InputError(path, f"not a tcp model file: no {_META_KEY!r} entry (expected the model.npz that `tcp train` writes)")
            document = json.loads(str(z[_META_KEY][()]))
    except InputError:
        raise
    except Exception as e:  # not a zip/npz, truncated, bad JSON
        raise InputError(path, f"not a tcp model file ({type(e).__name__}: {e}); expected the model.npz that `tcp train` writes") from None
    if not isinstance(document, dict):
        raise InputError(path, "not a tcp model file: its metadata is not a JSON object")
    format_version(document, path)  # InputError naming both versions when this tcp cannot read it
    return document


def check_model_targets(document: dict, source) -> None:
    """Refuse a model document that would make loading it run anything but registered stages.

    The stage configs (``meta.stages.<kind>``, ``meta.regressor``, a trainable descriptor's
    ``descriptor.config``) are checked by :func:`tcp.core.plugins.check_stage_node` for their kind; the
    regressors' classes and states by :func:`tcp.model.check_regressor_entry`; every other value of the
    document must hold no ``_target_`` and none of Hydra's special keys, at any depth. Nothing is imported
    or built here.

    Raises
    ------
    tcp.core.errors.ConfigError
        One line naming ``source``, the refused node's path in the document and the target or key.
    """
    from tcp.model.gated import check_regressor_entry  # deferred: tcp.model.gated imports torch and GPyTorch

    source = str(source)
    stages = plugins.discover_stages()
    rest = dict(document)
    meta = rest.pop("meta", None)
    meta = dict(meta) if isinstance(meta, dict) else meta
    if isinstance(meta, dict):
        stage_cfgs = meta.pop(contracts.META_STAGES, None)
        if isinstance(stage_cfgs, dict):
            for kind, node in stage_cfgs.items():
                if kind not in KINDS:
                    raise ConfigError(f"{source}: meta.stages.{kind}: unknown stage kind; allowed: {sorted(KINDS)}")
                plugins.check_stage_node(kind, node, source, stages, where=f"meta.stages.{kind}")
        elif stage_cfgs is not None:
            plugins.check_plain_value(stage_cfgs, source, "meta.stages")
        if meta.get(contracts.META_REGRESSOR) is not None:
            plugins.check_stage_node("regressor", meta.pop(contracts.META_REGRESSOR), source, stages, where="meta.regressor")
    plugins.check_plain_value(meta, source, "meta")
    descriptor = rest.pop("descriptor", None)
    if isinstance(descriptor, dict) and descriptor.get("config") is not None:
        descriptor = dict(descriptor)
        plugins.check_stage_node("descriptor", descriptor.pop("config"), source, stages, where="descriptor.config")
    plugins.check_plain_value(descriptor, source, "descriptor")
    regressors = rest.pop("regressors", None)
    if isinstance(regressors, dict):
        for name, entry in regressors.items():
            check_regressor_entry(entry, source, f"regressors.{name}", stages)
    else:
        plugins.check_plain_value(regressors, source, "regressors")
    for key, value in rest.items():
        plugins.check_plain_value(value, source, str(key))


# ---- the predictor ---------------------------------------------------------------------------------


class Predictor:
    """Stages and TNUD-gated model of a trained run, ready to predict one image at a time.

    Build it with :meth:`load`. Call it with an RGB ``uint8`` image of the model's camera
    (``predictor.calibration``): ``predictor(image) -> FramePrediction``.

    Attributes
    ----------
    model : tcp.model.GatedModel
    stages : dict
        ``tnud``, ``roi``, ``descriptor``: built from the configs saved in the model.
    calibration : tcp.robot.camera.Calibration
    robot : tcp.robot.geometry.RobotGeometry
    source : str
        The model file.
    bag : dict or None
        How ROS bags are read (fields of :class:`tcp.data.rosbag.RosbagConfig`; ``None``: the defaults):
        the training run's ``data.bag`` where it had one, updated by :meth:`load`'s ``bag``.
    cost_range : (float, float)
        The training targets' range (a fixed colour scale for overlays and costmaps).
    notes : collections.Counter
        The descriptor's deliberate departures counted over every frame predicted.
    speed_input : tcp.model.speed.SpeedInput or None
        A speed-aware model's training speed range (its metadata ``speed_input``); None: speed-blind.
    """

    def __init__(self, model, stages, calibration, robot, combine="none", tnud_enabled=True, source="model", bag=None,
                 speed_input=None):
        if combine not in contracts.COMBINES:
            raise InputError(source, f"meta {contracts.META_COMBINE!r} must be one of {list(contracts.COMBINES)}, got {combine!r}")
        self.model, self.stages = model, stages
        self.calibration, self.robot = calibration, robot
        self.combine, self.tnud_enabled, self.source = combine, bool(tnud_enabled), str(source)
        self.bag = None if bag is None else dict(bag)
        self.notes = Counter()
        self.cost_range = _target_range(model)
        self.speed_input = speed_input

    # -- construction ------------------------------------------------------------------------------

    @classmethod
    def load(cls, ref, tracking_uri: str | None = None, calibration=None, bag=None) -> "Predictor":
        """Load a model file, MLflow run id or artifact URI (see :func:`resolve_model`).

        Parameters
        ----------
        ref : str or Path
        tracking_uri : str, optional
            MLflow store for run ids and ``runs:/`` URIs.
        calibration : tcp.robot.camera.Calibration, optional
            Use this camera instead of the model's (the camera that took the images to predict).
        bag : mapping, optional
            ROS bag reading options (:class:`tcp.data.rosbag.RosbagConfig` fields) over those the model
            was trained with (its ``data.bag``, where it had one): see :func:`merge_bag_options`.

        Raises
        ------
        InputError
            Not a model file, a model written by an incompatible tcp (format or metadata), a model
            without its calibration (and none given), a stage that cannot be built here.
        """
        from tcp.model.gated import GatedModel  # deferred: torch and GPyTorch, imported when a model is loaded

        path = resolve_model(ref, tracking_uri)
        document = read_model_document(path)
        check_model_targets(document, path)  # before anything is imported or built
        version = document.get("tcp_version")
        try:
            model = GatedModel.load(path)
        except (ValueError, KeyError, TypeError) as e:
            raise InputError(path, f"cannot read the model written by tcp {version}: {e}") from None
        meta = model.meta or {}
        missing = [k for k in REQUIRED_META if k not in meta]
        if missing:
            raise InputError(path, f"model metadata lacks {missing} (written by tcp {version}; tcp {tcp.__version__} needs "
                                   f"{list(REQUIRED_META) + [contracts.META_CALIBRATION]}); retrain the model with this tcp")
        if calibration is None:
            if not meta.get(contracts.META_CALIBRATION):
                raise InputError(path, f"the model carries no camera calibration (metadata key {contracts.META_CALIBRATION!r}): the ROIs "
                                       "cannot be placed in the image; retrain with this tcp or pass the camera's "
                                       "calibration (Predictor.load(..., calibration=...), tcp predict --calibration run.yaml)")
            calibration = Calibration.from_dict(meta[contracts.META_CALIBRATION], source=f"{path} (calibration)")
        robot = RobotGeometry.from_dict(meta[contracts.META_ROBOT], source=f"{path} (robot)")
        stages = _build_stages(meta[contracts.META_STAGES], path)
        _check_rois_inside(stages["roi"], calibration, robot, path)
        if stages["descriptor"].trainable:  # its fitted state travels in the model file
            try:
                model.restore_descriptor(stages["descriptor"])
            except ValueError as e:
                raise InputError(path, f"cannot restore the model's trained descriptor: {e}") from None
        speed_input = SpeedInput.from_meta(meta, path)
        d_model = model.regressors["pooled"]
        n_feat = _n_features(d_model)
        want = contracts.combined_width(stages["descriptor"].dim, meta[contracts.META_COMBINE]) + (speed_input is not None)
        if n_feat is not None and n_feat != want:
            with_speed = " with the speed" if speed_input is not None else ""
            raise InputError(path, f"the regressor takes {n_feat} features but the saved descriptor gives "
                                   f"{want}{with_speed}; the model file is inconsistent")
        names = meta.get(contracts.META_FEATURE_NAMES)
        if speed_input is not None and isinstance(names, list) and names and names[-1] != SPEED_FEATURE:
            raise InputError(path, f"the model records a speed input but its last feature is {names[-1]!r}, not "
                                   f"{SPEED_FEATURE!r}; the model file is inconsistent")
        bag = merge_bag_options(model_bag_options(meta.get(contracts.META_BAG), path), bag, source=f"{path} (bag options)")
        return cls(model, stages, calibration, robot, combine=meta[contracts.META_COMBINE], tnud_enabled=meta[contracts.META_TNUD_ENABLED],
                   source=path, bag=bag, speed_input=speed_input)

    def check_speed(self, speed, option: str = "speed=", where=None) -> tuple:
        """``(speed, speed_extrapolation)`` for a planned speed (m/s, or None) asked of this model
        (:func:`tcp.model.speed.check_speed`); ``(None, None)`` for a speed-blind model asked without one.

        Raises
        ------
        InputError
            Naming ``where`` (default: the model file) and ``option``: a speed-aware model without a speed,
            a speed-blind model with one, a speed that is not a finite number > 0.
        """
        return check_speed(self.speed_input, speed, self.source if where is None else where, option)

    # -- one frame ---------------------------------------------------------------------------------

    def __call__(self, image, frame_id=None, source="image", calibration=None, robot=None,
                 speed=None) -> FramePrediction:
        """Predict one RGB ``uint8`` image ``(H, W, 3)`` of the model's camera size, at the planned ``speed``
        (m/s; required by a speed-aware model, refused by a speed-blind one: :meth:`check_speed`).

        Raises
        ------
        InputError
            The image is not RGB uint8 or its size does not match the calibration; the speed is missing,
            not wanted or not a speed > 0.
        tcp.core.errors.FrameError
            The ROIs leave the image (``roi_outside_image``).
        """

        cal = self.calibration if calibration is None else calibration
        robot = self.robot if robot is None else robot
        speed, extrapolation = self.check_speed(speed)
        self.check_image(image, source, cal)
        try:
            out = process_image(image, cal, robot, self.stages["roi"], self.stages["tnud"], self.stages["descriptor"])
        except FrameError as e:
            detail = str(e).removeprefix(f"frame {e.frame_id}: ").removeprefix(f"{e.reason} ")
            raise FrameError(frame_id if frame_id is not None else source, e.reason, detail.strip("()")) from None
        self.notes.update(out.notes)
        label = np.asarray(self.stages["tnud"].label(out.tnud), dtype=bool) if self.tnud_enabled else np.zeros(2, bool)
        feats = out.features
        if self.combine == "none":
            X, lab = feats, label
        else:
            X = contracts.combine_rois(feats[None], self.combine)
            lab = label.any(keepdims=True)
        if speed is not None:  # the model's last input column (tcp.model.speed)
            X = append_speed(X, speed)
        pred = self.model.predict(X, lab) if self.tnud_enabled else self.model.predict_pooled(X)
        fields = _prediction_fields(pred)
        if self.combine != "none":
            fields = {k: np.repeat(v, 2) for k, v in fields.items()}
            label = np.repeat(lab, 2)
        return FramePrediction(source=str(source), frame_id=frame_id, non_uniform=label, polygons=out.rois.polygons,
                               per_frame=self.combine != "none", speed=speed, speed_extrapolation=extrapolation,
                               **fields)

    def check_image(self, image, source="image", calibration=None):
        """InputError unless ``image`` is an RGB uint8 array of the calibration's size."""
        cal = self.calibration if calibration is None else calibration
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise InputError(source, f"expected an RGB uint8 image of shape (H, W, 3), got shape {image.shape} and dtype {image.dtype}")
        if image.shape[:2] != (cal.height, cal.width):
            raise InputError(source, f"image is {image.shape[1]} x {image.shape[0]} pixels but the model's camera calibration "
                                     f"({self.source}) is for {cal.width} x {cal.height}; predict images of that camera, "
                                     "or pass its calibration")

    def predict_file(self, path, frame_id=None, speed=None) -> FramePrediction:
        """Read an image file (JPEG, PNG, ...) and predict it (at the planned ``speed``, m/s)."""

        return self(runlog.read_image(path, frame_id=frame_id), frame_id=frame_id, source=str(path), speed=speed)

    # -- many frames -------------------------------------------------------------------------------

    def iter_path(self, path, progress=False, speed=None) -> Iterator[tuple]:
        """Yield ``(FramePrediction | Skipped, image | None)`` per frame of an image, folder, run log or ROS bag,
        every frame at the planned ``speed`` (m/s; see :meth:`check_speed`).

        In a folder, run log or bag an unreadable image, one of the wrong size or one whose ROIs leave it is
        yielded as :class:`Skipped` and the rest are still predicted; a single image raises instead.
        """
        self.check_speed(speed)  # before the input is read
        yield from self._iter_items(path, self._items(path), progress, speed=speed)

    def _iter_items(self, path, resolved, progress=False, speed=None) -> Iterator[tuple]:
        """:meth:`iter_path` over the ``(kind, items, run)`` that :meth:`_items` made of ``path``."""
        kind, items, run = resolved
        self.check_speed(speed)  # a bad speed raises before the first frame, never as a skip
        if kind == "image":
            image = runlog.read_image(items[0][0])
            yield self(image, source=str(items[0][0]), speed=speed), image
            return
        from tqdm import tqdm

        cal, robot = (run.calibration, run.robot) if run is not None else (None, None)
        poses = _frame_poses(run) if run is not None else None
        for j, (file, fid) in enumerate(tqdm(items, desc=Path(path).name, unit="frame", disable=not progress)):
            result, image = self._predict_item(file, fid, cal, robot, speed)
            if run is not None and isinstance(result, FramePrediction):
                result.t, result.pose = float(run.frame_t[j]), poses[j]
            yield result, image

    def predict_path(self, path, progress=False, speed=None) -> PathPrediction:
        """Predict an image, a folder of images, a run-log folder or a ROS bag at the planned ``speed`` (m/s)
        (see :meth:`iter_path`)."""
        self.check_speed(speed)
        resolved = self._items(path)
        kind, _, run = resolved
        result = PathPrediction(input=str(path), kind=kind, run=run)
        for item, _ in self._iter_items(path, resolved, progress=progress, speed=speed):
            (result.frames if isinstance(item, FramePrediction) else result.skipped).append(item)
        return result

    def _predict_item(self, file, frame_id, calibration, robot, speed=None):
        try:
            image = runlog.read_image(file, frame_id=frame_id)
        except InputError as e:
            return Skipped(str(file), frame_id, "unreadable", str(e)), None
        try:
            self.check_image(image, str(file), calibration)
        except InputError as e:
            return Skipped(str(file), frame_id, "size_mismatch", str(e)), None
        try:
            frame = self(image, frame_id=frame_id, source=str(file), calibration=calibration, robot=robot, speed=speed)
            return frame, image
        except FrameError as e:
            return Skipped(str(file), frame_id, e.reason, str(e)), None

    def _items(self, path):
        """(kind, [(file, frame_id)], run log or None) of an input path.

        A ROS bag is read into a RunLog (:func:`tcp.data.rosbag.read_rosbag`: its frames extracted once to
        the cache), so its frames are image files like a run log's.
        """
        path = Path(path)
        if is_bag(path):
            run = read_rosbag(path, self.bag)
            return "rosbag", _run_items(run), run
        if path.is_file():
            return "image", [(path, None)], None
        if not path.is_dir():
            raise InputError(path, "no such file or folder; expected an image, a folder of images, a run-log folder "
                                   "(with run.yaml) or a ROS bag (a .bag file or a ROS 2 bag folder with metadata.yaml)")
        if (path / "run.yaml").is_file():
            run = read_runlog(path)
            return "runlog", _run_items(run), run
        files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise InputError(path, f"the folder holds no images ({', '.join(IMAGE_SUFFIXES)}), no run.yaml and no ROS 2 bag "
                                   "(metadata.yaml)")
        return "folder", [(f, None) for f in files], None


# ---- helpers ---------------------------------------------------------------------------------------


def model_bag_options(options, source) -> dict | None:
    """A model's saved bag options (its metadata ``bag``) without the machine-local paths
    (:data:`tcp.data.rosbag.LOCAL_OPTIONS`: ``cache_dir``, ``side_file``), which a model file must not choose:
    where prediction writes its frames, which side file it reads. A path found there is logged and ignored;
    the user's own bag options (``--bag``, ``--bag-config``, ``Predictor.load(bag=...)``) may set them."""
    import logging

    if not isinstance(options, dict):
        return options  # None, or not a mapping: merge_bag_options names it
    ignored = {k: options[k] for k in LOCAL_OPTIONS if options.get(k) is not None}
    if ignored:
        logging.getLogger(__name__).warning("%s: ignored the model's bag option(s) %s: a model file chooses no local "
                                            "path (set them with --bag)", source, ignored)
    return shareable_options(options)


def merge_bag_options(base, override, source="bag options") -> dict | None:
    """ROS bag reading options ``override`` over ``base`` (each a mapping of
    :class:`tcp.data.rosbag.RosbagConfig` fields, or ``None``); ``topics`` merges per topic. The result
    is validated (an unknown field or a bad value raises ConfigError naming it); ``None`` when both are."""
    if base is None and override is None:
        return None
    out = dict(base or {})
    for key, value in dict(override or {}).items():
        if key == "topics" and isinstance(value, dict) and isinstance(out.get("topics"), dict):
            out["topics"] = {**out["topics"], **value}
        else:
            out[key] = value
    RosbagConfig.coerce(dict(out), source=source)
    return out


def parse_bag_options(pairs, config_file=None) -> dict | None:
    """``tcp predict``'s ``--bag-config FILE`` (a YAML mapping of bag options, or a run's ``config.yaml``,
    whose ``data.bag`` is taken) and ``--bag KEY=VALUE`` pairs (values in YAML; ``topics.image=/cam``
    sets one topic) as one mapping, the pairs over the file; ``None`` when neither is given."""
    import yaml

    options = None
    if config_file is not None:
        path = Path(config_file)
        try:
            loaded = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as e:
            raise InputError(path, f"cannot read the bag options: {e}") from None
        if isinstance(loaded, dict) and isinstance(loaded.get("data"), dict) and "bag" in loaded["data"]:
            loaded = loaded["data"]["bag"]
        if not isinstance(loaded, dict):
            raise InputError(path, "expected a YAML mapping of bag options (e.g. imu_axis: x), or a run's config.yaml "
                                   "with data.bag")
        options = dict(loaded)
    for pair in pairs or []:
        key, sep, text = pair.partition("=")
        if not sep or not key:
            raise InputError("--bag", f"expected KEY=VALUE (e.g. imu_axis=x or topics.image=/camera/image), got {pair!r}")
        value = yaml.safe_load(text) if text else None
        options = dict(options or {})
        if key.startswith("topics."):
            options["topics"] = {**dict(options.get("topics") or {}), key[len("topics."):]: value}
        else:
            options[key] = value
    return options


def _build_stages(stage_cfgs, path) -> dict:
    from omegaconf import OmegaConf

    stages = {}
    for kind in ("tnud", "roi", "descriptor"):
        cfg = stage_cfgs.get(kind) if isinstance(stage_cfgs, dict) else None
        if not isinstance(cfg, dict) or "_target_" not in cfg:
            raise InputError(path, f"model metadata 'stages.{kind}' is missing or has no _target_ (written by an incompatible tcp)")
        try:
            stages[kind] = plugins.instantiate(OmegaConf.create(cfg), kind=kind, source=path)
        except ConfigError as e:
            raise InputError(path, f"the model's {kind} stage {cfg['_target_']} cannot be built here ({e}); "
                                   "is the plugin that provides it installed?") from None
    return stages


def _check_rois_inside(roi, calibration, robot, path) -> None:
    """InputError when the ROI stage's polygons (camera and robot only, the same for every frame) leave the image."""
    uv = np.asarray(roi.polygons(calibration, robot), dtype=np.float64).reshape(-1, 2)
    W, H = calibration.width, calibration.height
    if not (np.all(np.isfinite(uv)) and np.all((uv >= 0) & (uv <= [W - 1, H - 1]))):
        raise InputError(path, f"the camera calibration and robot geometry place the ROIs outside the {W} x {H} image "
                               f"(corners {np.round(uv, 1).tolist()}); every frame would be skipped")


def _run_items(run) -> list:
    return [(run.image_path(i), int(run.frame_id[i])) for i in range(run.frame_id.size)]


def _n_features(regressor):
    try:
        return int(np.asarray(regressor.get_state()["X_train"]).shape[1])
    except Exception:
        return None


def _target_range(model) -> tuple:
    try:
        y = np.asarray(model.regressors["pooled"].get_state()["y_train"], dtype=np.float64)
        lo, hi = float(np.min(y)), float(np.max(y))
        if np.isfinite(lo) and np.isfinite(hi) and hi > lo:
            return lo, hi
    except Exception:
        pass
    return 0.0, 1.0


def _prediction_fields(pred) -> dict:
    mean = np.asarray(pred.mean, dtype=np.float64)
    std = np.asarray(pred.std_y, dtype=np.float64)
    q05 = mean - Z95 * std if pred.q05 is None else np.asarray(pred.q05, dtype=np.float64)
    q95 = mean + Z95 * std if pred.q95 is None else np.asarray(pred.q95, dtype=np.float64)
    return {"mean": mean, "std": std, "std_f": np.asarray(pred.std_f, dtype=np.float64), "q05": q05, "q95": q95}


def _frame_poses(run) -> np.ndarray:
    """(F, 3) odometry pose (z, x, heading) at each frame time, linear interpolation."""
    heading = np.unwrap(run.odom_heading)
    return np.column_stack([np.interp(run.frame_t, run.odom_t, v) for v in (run.odom_z, run.odom_x, heading)])


# ---- overlay ---------------------------------------------------------------------------------------


def cost_colours(values, cost_range, cmap=COLORMAP) -> np.ndarray:
    """(n, 3) uint8 RGB colours of costs on a fixed scale ``cost_range = (lo, hi)`` (clipped)."""
    import matplotlib

    lo, hi = cost_range
    v = np.clip((np.asarray(values, dtype=np.float64) - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    return (np.asarray(matplotlib.colormaps[cmap](v))[..., :3] * 255).round().astype(np.uint8)


def draw_overlay(image, frame: FramePrediction, cost_range, unit="g", cmap=COLORMAP) -> np.ndarray:
    """The image with its ROIs filled and outlined in their cost colour, value, +-sigma and TNUD label beside
    each, and a colour scale on the right. Returns a new RGB uint8 image."""
    import cv2

    out = np.ascontiguousarray(image).copy()
    H, W = out.shape[:2]
    s = max(H / 1080.0, 0.4)
    colours = cost_colours(frame.mean, cost_range, cmap)
    fill = out.copy()
    for k in range(2):
        poly = np.round(frame.polygons[k]).astype(np.int32)
        cv2.fillPoly(fill, [poly], tuple(int(c) for c in colours[k]))
    out = cv2.addWeighted(fill, 0.4, out, 0.6, 0)
    font, th = cv2.FONT_HERSHEY_SIMPLEX, max(1, int(round(2 * s)))
    for k in range(2):
        poly = np.round(frame.polygons[k]).astype(np.int32)
        cv2.polylines(out, [poly], True, tuple(int(c) for c in colours[k]), max(2, int(round(4 * s))), cv2.LINE_AA)
        lines = [f"{frame.mean[k]:.3f} {unit}", f"+-{frame.std[k]:.3f}", "non-uniform" if frame.non_uniform[k] else "uniform"]
        fs = 1.0 * s
        widths = [cv2.getTextSize(t, font, fs, th)[0][0] for t in lines]
        y = int(frame.polygons[k][:, 1].mean())
        x = int(frame.polygons[k][:, 0].min()) - max(widths) - int(15 * s) if k == 0 else int(frame.polygons[k][:, 0].max()) + int(15 * s)
        x = int(np.clip(x, 5, max(5, W - max(widths) - 5)))
        for j, t in enumerate(lines):
            yy = y + int((j - 1) * 38 * s)
            cv2.putText(out, t, (x, yy), font, fs, (0, 0, 0), th + 3, cv2.LINE_AA)
            cv2.putText(out, t, (x, yy), font, fs, (255, 255, 255), th, cv2.LINE_AA)
    _draw_scale(out, cost_range, unit, cmap, s)
    return out


def _draw_scale(out, cost_range, unit, cmap, s):
    import cv2

    H, W = out.shape[:2]
    bh, bw = int(H * 0.5), max(8, int(30 * s))
    x0, y0 = W - bw - int(140 * s), int(H * 0.08)
    ramp = cost_colours(np.linspace(cost_range[1], cost_range[0], bh), cost_range, cmap)  # top = high
    out[y0:y0 + bh, x0:x0 + bw] = ramp[:, None, :]
    cv2.rectangle(out, (x0, y0), (x0 + bw, y0 + bh), (0, 0, 0), max(1, int(2 * s)))
    font, fs, th = cv2.FONT_HERSHEY_SIMPLEX, 0.7 * s, max(1, int(round(2 * s)))
    for f in (0.0, 0.5, 1.0):
        v = cost_range[1] - f * (cost_range[1] - cost_range[0])
        y = y0 + int(f * (bh - 1))
        cv2.line(out, (x0 + bw, y), (x0 + bw + int(8 * s), y), (0, 0, 0), th)
        for colour, extra in (((0, 0, 0), 3), ((255, 255, 255), 0)):
            cv2.putText(out, f"{v:.2f}", (x0 + bw + int(12 * s), y + int(8 * s)), font, fs, colour, th + extra, cv2.LINE_AA)
    for colour, extra in (((0, 0, 0), 3), ((255, 255, 255), 0)):
        cv2.putText(out, f"cost ({unit})", (x0 - int(20 * s), y0 - int(15 * s)), font, fs, colour, th + extra, cv2.LINE_AA)


def write_image_atomic(path, rgb):
    """Write an RGB uint8 image (format by suffix) via a temporary file and a rename."""
    import cv2

    path = Path(path)
    ok, buf = cv2.imencode(path.suffix or ".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"could not encode {path}")
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())
    return path


def overlay_name(frame: FramePrediction) -> str:
    return f"{frame.frame_id:06d}.png" if frame.frame_id is not None else Path(frame.source).stem + ".png"


# ---- output files ----------------------------------------------------------------------------------

CSV_COLUMNS = ("source", "frame_id", "t", "side", "non_uniform", "mean", "std", "std_f", "q05", "q95", "z", "x",
               "heading", "speed", "speed_extrapolation")
"""One row per ROI; ``speed`` (m/s) and ``speed_extrapolation`` are empty for a speed-blind model."""


def write_predictions(path, result: PathPrediction, model_source="") -> Path:
    """CSV (one row per ROI) or JSON (frames with ROIs and polygons, plus the skipped frames) by suffix."""
    import csv

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".json"):
        raise InputError(path, f"unknown output format {path.suffix!r}; expected a .csv or .json file name")
    with atomic_path(path) as tmp:
        if suffix == ".csv":
            with open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
                w.writeheader()
                for fr in result.frames:
                    for row in fr.rows():
                        w.writerow({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in row.items()})
        else:
            doc = {"tcp_version": tcp.__version__, "model": str(model_source), "input": result.input, "kind": result.kind,
                   "n_frames": len(result.frames), "n_skipped": len(result.skipped), "skipped_counts": result.skip_counts,
                   "skipped": [vars(s) for s in result.skipped], "frames": [fr.to_dict() for fr in result.frames]}
            tmp.write_text(json.dumps(doc, indent=1))
    return path


# ---- the command -----------------------------------------------------------------------------------


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="tcp predict",
        description="Predict the traversability cost (TNUD label and per wheel-track ROI mean, std, 5/95% quantiles) "
                    "for an image, a folder of images, a run-log folder or a ROS bag, with the stages the model was "
                    "trained with.")
    p.add_argument("input", type=Path, help="an image, a folder of images, a run-log folder (with run.yaml), or a ROS bag "
                                            "(a ROS 1 .bag file or a ROS 2 bag folder, with its tcp_extrinsics.yaml)")
    p.add_argument("--model", required=True, help="model.npz, an MLflow run id, or an artifact URI (runs:/<id>/model.npz)")
    p.add_argument("--tracking-uri", default=None, help="MLflow store for run ids (default $MLFLOW_TRACKING_URI, else sqlite:///<CWD>/outputs/mlflow.db)")
    p.add_argument("--out", type=Path, default=None, help="predictions file: .csv (one row per ROI) or .json (default: CSV on stdout)")
    p.add_argument("--overlay", type=Path, default=None, metavar="DIR", help="write each frame with its ROIs coloured by predicted cost")
    p.add_argument("--costmap", type=Path, default=None, metavar="DIR", help="run logs and bags: write a metric costmap (PNG + ROS map_server YAML/PGM)")
    p.add_argument("--resolution", type=float, default=0.05, help="costmap cell size in metres (default 0.05)")
    p.add_argument("--cost-range", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="colour/occupancy scale of overlays and costmaps (default: the training targets' range)")
    p.add_argument("--speed", type=float, default=None, metavar="M/S",
                   help="the planned speed (m/s) to predict the cost at: required by a model trained with "
                        "features.speed=true, refused by one trained without; a speed outside the training speeds is "
                        "predicted and flagged (column speed_extrapolation)")
    p.add_argument("--calibration", type=Path, default=None, help="a run.yaml whose camera replaces the model's calibration")
    p.add_argument("--bag-config", type=Path, default=None, metavar="FILE",
                   help="ROS bags: a YAML file of bag options (the fields of data.bag), or a training run's config.yaml "
                        "(default: the options the model was trained with, else the defaults)")
    p.add_argument("--bag", action="append", default=[], metavar="KEY=VALUE",
                   help="ROS bags: one bag option over --bag-config, e.g. --bag imu_axis=x --bag topics.image=/cam/image "
                        "(repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv=None) -> int:
    """``tcp predict``: returns 0 when at least one frame was predicted, 1 on an error (printed, no traceback)."""
    args = parser().parse_args(argv)
    try:
        return _main(args)
    except TcpError as e:
        print(f"tcp predict: error: {e}", file=sys.stderr)
        return 1


def _main(args) -> int:
    if args.out is not None and args.out.suffix.lower() not in (".csv", ".json"):
        raise InputError(args.out, f"unknown output format {args.out.suffix!r}; expected a .csv or .json file name")
    if args.resolution <= 0:
        raise InputError("--resolution", f"must be > 0 metres, got {args.resolution}")
    calibration = None
    if args.calibration is not None:
        calibration = _calibration_from(args.calibration)
    bag = parse_bag_options(args.bag, args.bag_config)
    predictor = Predictor.load(args.model, tracking_uri=args.tracking_uri, calibration=calibration, bag=bag)
    speed, extrapolation = predictor.check_speed(args.speed, option="--speed")
    if extrapolation:
        lo, hi = predictor.speed_input.low, predictor.speed_input.high
        print(f"tcp predict: --speed {speed:g} m/s lies outside the training speeds {lo:.3g}-{hi:.3g} m/s: "
              "predicted as an extrapolation (column speed_extrapolation)", file=sys.stderr)
    cost_range = tuple(args.cost_range) if args.cost_range else predictor.cost_range
    if cost_range[1] <= cost_range[0]:
        raise InputError("--cost-range", f"HI must exceed LO, got {cost_range}")
    resolved = predictor._items(args.input)
    kind, _, run = resolved
    if args.costmap is not None and run is None:
        raise InputError(args.input, "--costmap needs a run-log folder (with run.yaml and odometry) or a ROS bag as INPUT")
    result = PathPrediction(input=str(args.input), kind=kind, run=run)
    progress = not args.no_progress and kind != "image"
    for item, image in predictor._iter_items(args.input, resolved, progress=progress, speed=speed):
        if isinstance(item, Skipped):
            result.skipped.append(item)
            print(f"tcp predict: skipped {item.source}: {item.reason}", file=sys.stderr)
            continue
        result.frames.append(item)
        if args.overlay is not None:
            write_image_atomic(args.overlay / overlay_name(item), draw_overlay(image, item, cost_range))
    if not result.frames:
        first = result.skipped[0] if result.skipped else None
        raise InputError(args.input, f"no frame could be predicted: {len(result.skipped)} skipped {result.skip_counts}"
                                     + (f"; first: {first.detail}" if first else ""))
    if args.out is None:
        _write_csv_stdout(result)
    else:
        write_predictions(args.out, result, predictor.source)
        print(f"wrote {args.out}", file=sys.stderr)
    if args.costmap is not None:
        roi = predictor.stages["roi"]
        paths = costmap.write_run_costmap(args.costmap, result, roi.ground_interval(result.run.calibration), result.run.robot,
                                          resolution=args.resolution, cost_range=cost_range)
        print(f"wrote {', '.join(str(p) for p in paths.values())}", file=sys.stderr)
    print(result.summary(), file=sys.stderr)
    if predictor.notes:
        print(f"descriptor notes: {dict(predictor.notes)}", file=sys.stderr)
    return 0


def _write_csv_stdout(result):
    import csv

    w = csv.DictWriter(sys.stdout, fieldnames=CSV_COLUMNS)
    w.writeheader()
    for fr in result.frames:
        for row in fr.rows():
            w.writerow({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in row.items()})


def _calibration_from(path):
    import yaml

    path = Path(path)
    if path.is_dir():
        path = path / "run.yaml"
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise InputError(path, f"cannot read the calibration ({e}); expected a run.yaml with a 'camera' section") from None
    if not isinstance(doc, dict) or "camera" not in doc:
        raise InputError(path, "expected a run.yaml with a 'camera' section")
    return Calibration.from_dict(doc["camera"], source=path)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
