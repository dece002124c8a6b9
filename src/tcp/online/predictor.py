"""Online prediction: the traversability cost of the terrain ahead from new images (issue 7).

A :class:`Predictor` rebuilds, from a trained ``model.npz``, exactly the stages training ran (the stage
configs saved in the model) and runs them through the same per-frame function
(:func:`tcp.data.perframe.process_image`: ROI extraction -> TNUD -> descriptor), then the TNUD-gated
regressor. One code path: an image of the training run gets the prediction the model gave its features.

Example
-------
>>> from tcp.online.predict import Predictor      # the public path (this module: tcp.online.predictor)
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
wraps it (:mod:`tcp.online.predict`).

Model references (:func:`tcp.online.model_file.resolve_model`): a file path; an MLflow artifact URI
(``runs:/<run id>/model.npz``, ``models:/...``, ``mlflow-artifacts:/...``), downloaded with
``mlflow.artifacts.download_artifacts`` from ``--tracking-uri`` / ``$MLFLOW_TRACKING_URI`` /
``sqlite:///<CWD>/outputs/mlflow.db``; or a bare run id (32 hex digits), read as ``runs:/<id>/model.npz``. The MLflow pyfunc model a run logs (``runs:/<id>/model``,
:mod:`tcp.online.serving`) carries the same file, so it is a model reference too.

Speed (issue 17): a model trained with ``features.speed=true`` takes the planned speed (m/s) as its last
input column (:mod:`tcp.model.speed`): ``predictor(image, speed=0.4)``, ``predictor.predict_path(path,
speed=0.4)``, ``tcp predict --speed 0.4``. Asked without a speed it raises an InputError naming the option;
a speed outside the speeds it was trained on is still predicted, with ``speed_extrapolation`` True in the
result (:class:`FramePrediction`, the CSV and JSON). A speed-blind model (``features.speed=false``, or a
model of a tcp before issue 17) given a speed refuses it rather than ignore it: it would answer the same
cost at every speed, which a planner asking "how rough at 0.4 m/s?" must not mistake for an answer.

The rooms: the per-frame results (:mod:`tcp.online.results`), the model file's reading and trust checks
(:mod:`tcp.online.model_file`), bag options (:mod:`tcp.online.bagopts`), overlays (:mod:`tcp.online.overlay`),
the predictions file (:mod:`tcp.online.outputs`) and the command with the public API (:mod:`tcp.online.predict`).

Quantiles: ``q05``/``q95`` are the regressor's own when its :class:`~tcp.stages.regressor.Prediction`
carries them (exact ones, e.g. under a log target transform), else ``mean -+ 1.645 std`` (Gaussian).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, cast

import numpy as np

import tcp
from tcp.core import contracts, plugins
from tcp.core.errors import ConfigError, FrameError, InputError
from tcp.data import runlog  # runlog.read_image looked up at call time (tests spy on it)
from tcp.data.perframe import process_image
from tcp.data.rosbag.reader import read_rosbag
from tcp.data.runlog import read_runlog
from tcp.data.sources import is_bag
from tcp.model.speed import SPEED_FEATURE, SpeedInput, append_speed, check_speed
from tcp.online.bagopts import merge_bag_options, model_bag_options
from tcp.online.model_file import check_model_targets, read_model_document, resolve_model
from tcp.online.results import FramePrediction, PathPrediction, Skipped
from tcp.robot.camera import Calibration
from tcp.robot.geometry import RobotGeometry
from tcp.stages.roi import RoiPatches

Z95 = 1.6448536269514722
"""Standard normal 95% quantile: the Gaussian q05/q95 are mean -+ Z95 * std."""
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
REQUIRED_META = contracts.REQUIRED_META


@dataclass(frozen=True)
class StagedFrame:
    """One image after the image stages (:meth:`Predictor.extract`), before the regressor (:meth:`Predictor.regress`).

    Attributes
    ----------
    features : (2, d) float64
        The descriptor's features per ROI (left, right).
    label : (2,) bool
        The TNUD label per ROI (all False when the model was trained without TNUD).
    rois : tcp.stages.roi.RoiPatches
        The ROI patches and their polygons in the image.
    frame_id : object
    source : str
    """

    features: np.ndarray
    label: np.ndarray
    rois: RoiPatches
    frame_id: Any
    source: str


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

    def __init__(
        self,
        model,
        stages,
        calibration,
        robot,
        combine="none",
        tnud_enabled=True,
        source="model",
        bag=None,
        speed_input=None,
    ):
        if combine not in contracts.COMBINES:
            raise InputError(
                source, f"meta {contracts.META_COMBINE!r} must be one of {list(contracts.COMBINES)}, got {combine!r}"
            )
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
        path = resolve_model(ref, tracking_uri)
        model, meta = _read_model(path)
        if calibration is None:
            calibration = _model_calibration(meta, path)
        robot = RobotGeometry.from_dict(meta[contracts.META_ROBOT], source=f"{path} (robot)")
        stages = _build_stages(meta[contracts.META_STAGES], path)
        _check_rois_inside(stages["roi"], calibration, robot, path)
        if stages["descriptor"].trainable:  # its fitted state travels in the model file
            try:
                model.restore_descriptor(stages["descriptor"])
            except ValueError as e:
                raise InputError(path, f"cannot restore the model's trained descriptor: {e}") from None
        speed_input = SpeedInput.from_meta(meta, path)
        _check_feature_width(model, meta, stages["descriptor"].dim, speed_input, path)
        bag = merge_bag_options(
            model_bag_options(meta.get(contracts.META_BAG), path), bag, source=f"{path} (bag options)"
        )
        return cls(
            model,
            stages,
            calibration,
            robot,
            combine=meta[contracts.META_COMBINE],
            tnud_enabled=meta[contracts.META_TNUD_ENABLED],
            source=path,
            bag=bag,
            speed_input=speed_input,
        )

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

    def __call__(
        self, image, frame_id=None, source="image", calibration=None, robot=None, speed=None
    ) -> FramePrediction:
        """Predict one RGB ``uint8`` image ``(H, W, 3)`` of the model's camera size, at the planned ``speed``
        (m/s; required by a speed-aware model, refused by a speed-blind one: :meth:`check_speed`).

        The same as ``predictor.regress(predictor.extract(image, ...), speed)``: the image stages, then the
        regressor (the two halves, for a caller that times them apart: :mod:`tcp.online.stream`).

        Raises
        ------
        InputError
            The image is not RGB uint8 or its size does not match the calibration; the speed is missing,
            not wanted or not a speed > 0.
        tcp.core.errors.FrameError
            The ROIs leave the image (``roi_outside_image``).
        """
        self.check_speed(speed)  # before the image is looked at
        return self.regress(self.extract(image, frame_id, source, calibration, robot), speed)

    def extract(self, image, frame_id=None, source="image", calibration=None, robot=None) -> StagedFrame:
        """The image stages of one RGB ``uint8`` image (:func:`tcp.data.perframe.process_image`: ROI
        extraction, TNUD, descriptor) and its TNUD label: the first half of :meth:`__call__`.

        Raises
        ------
        InputError
            The image is not RGB uint8 or its size does not match the calibration.
        tcp.core.errors.FrameError
            The ROIs leave the image (``roi_outside_image``).
        """
        cal = self.calibration if calibration is None else calibration
        robot = self.robot if robot is None else robot
        self.check_image(image, source, cal)
        try:
            out = process_image(image, cal, robot, self.stages["roi"], self.stages["tnud"], self.stages["descriptor"])
        except FrameError as e:
            detail = str(e).removeprefix(f"frame {e.frame_id}: ").removeprefix(f"{e.reason} ")
            raise FrameError(frame_id if frame_id is not None else source, e.reason, detail.strip("()")) from None
        self.notes.update(out.notes)
        label = np.asarray(self.stages["tnud"].label(out.tnud), dtype=bool) if self.tnud_enabled else np.zeros(2, bool)
        if out.features is None:  # only an unfitted trainable descriptor gives none; load restored the model's
            raise InputError(self.source, "the model's descriptor gave no features: its fitted state was not restored")
        return StagedFrame(
            features=out.features, label=label, rois=cast(RoiPatches, out.rois), frame_id=frame_id, source=str(source)
        )

    def regress(self, staged: StagedFrame, speed=None) -> FramePrediction:
        """The TNUD-gated regressor on the features of :meth:`extract`, at the planned ``speed`` (m/s; see
        :meth:`check_speed`): the second half of :meth:`__call__`.

        Raises
        ------
        InputError
            The speed is missing, not wanted or not a speed > 0.
        """
        speed, extrapolation = self.check_speed(speed)
        label = staged.label
        X, lab = self.model_inputs(staged, speed)
        pred = self.model.predict(X, lab) if self.tnud_enabled else self.model.predict_pooled(X)
        fields = _prediction_fields(pred)
        if self.combine != "none":
            fields = {k: np.repeat(v, 2) for k, v in fields.items()}
            label = np.repeat(lab, 2)
        return FramePrediction(
            source=staged.source,
            frame_id=staged.frame_id,
            non_uniform=label,
            polygons=staged.rois.polygons,
            per_frame=self.combine != "none",
            speed=speed,
            speed_extrapolation=extrapolation,
            **fields,
        )

    def model_inputs(self, staged: StagedFrame, speed=None) -> tuple[np.ndarray, np.ndarray]:
        """The regressor's input rows of one staged frame and their TNUD labels, as the model was trained:
        one row per ROI, or one per frame under ``pairing.combine``; the speed (m/s, a speed-aware model's
        last column: :mod:`tcp.model.speed`) appended where given. Returns ``(X (k, d), non_uniform (k,))``
        with k = 2 or 1. :meth:`regress` predicts these rows; the online learner (:mod:`tcp.online.learner`)
        learns from them, with the window speed as the speed."""
        feats, label = staged.features, staged.label
        if self.combine == "none":
            X, lab = feats, label
        else:
            X = contracts.combine_rois(feats[None], self.combine)
            lab = np.asarray(label.any(keepdims=True))
        if speed is not None:
            X = append_speed(X, speed)
        return np.asarray(X, dtype=np.float64), np.asarray(lab, dtype=bool)

    def check_image(self, image, source="image", calibration=None):
        """InputError unless ``image`` is an RGB uint8 array of the calibration's size."""
        cal = self.calibration if calibration is None else calibration
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise InputError(
                source,
                f"expected an RGB uint8 image of shape (H, W, 3), got shape {image.shape} and dtype {image.dtype}",
            )
        if image.shape[:2] != (cal.height, cal.width):
            raise InputError(
                source,
                f"image is {image.shape[1]} x {image.shape[0]} pixels but the model's camera calibration "
                f"({self.source}) is for {cal.width} x {cal.height}; predict images of that camera, "
                "or pass its calibration",
            )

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
        poses = _frame_poses(run) if run is not None else np.empty((0, 3))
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
            raise InputError(
                path,
                "no such file or folder; expected an image, a folder of images, a run-log folder "
                "(with run.yaml) or a ROS bag (a .bag file or a ROS 2 bag folder with metadata.yaml)",
            )
        if (path / "run.yaml").is_file():
            run = read_runlog(path)
            return "runlog", _run_items(run), run
        files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise InputError(
                path,
                f"the folder holds no images ({', '.join(IMAGE_SUFFIXES)}), no run.yaml and no ROS 2 bag "
                "(metadata.yaml)",
            )
        return "folder", [(f, None) for f in files], None


# ---- helpers ---------------------------------------------------------------------------------------


def model_stage(meta: dict, kind: str, source):
    """One stage of a model's metadata built (``stages.<kind>``, e.g. the motion stage the online learner labels
    with); InputError naming ``source`` as :meth:`Predictor.load` raises for the image stages."""
    return _build_stages(meta.get(contracts.META_STAGES), source, (kind,))[kind]


def _build_stages(stage_cfgs, path, kinds=("tnud", "roi", "descriptor")) -> dict:
    from omegaconf import OmegaConf

    stages = {}
    for kind in kinds:
        cfg = stage_cfgs.get(kind) if isinstance(stage_cfgs, dict) else None
        if not isinstance(cfg, dict) or "_target_" not in cfg:
            raise InputError(
                path, f"model metadata 'stages.{kind}' is missing or has no _target_ (written by an incompatible tcp)"
            )
        try:
            stages[kind] = plugins.instantiate(OmegaConf.create(cfg), kind=kind, source=path)
        except ConfigError as e:
            known = plugins.current_target(cfg["_target_"]) in plugins.registered_configs(kind)
            hint = "" if known else "; is the plugin that provides it installed?"  # else: the stage refused a value
            raise InputError(
                path, f"the model's {kind} stage {cfg['_target_']} cannot be built here ({e}){hint}"
            ) from None
    return stages


def _read_model(path) -> tuple:
    """``(model, meta)``: the :class:`tcp.model.gated.GatedModel` in the model file ``path`` (its targets
    checked before anything is imported or built) and its metadata, which holds every key this tcp needs."""
    from tcp.model.archive import ModelFileError  # deferred: the tcp.model package imports torch and GPyTorch
    from tcp.model.gated import GatedModel  # deferred: torch and GPyTorch, imported when a model is loaded

    document = read_model_document(path)
    check_model_targets(document, path)  # before anything is imported or built
    version = document.get("tcp_version")
    try:
        model = GatedModel.load(path)
    except ModelFileError:
        raise  # one line naming the file and the entry already
    except (ValueError, KeyError, TypeError, MemoryError, RecursionError) as e:
        raise InputError(path, f"cannot read the model written by tcp {version}: {e}") from None
    meta = model.meta or {}
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise InputError(
            path,
            f"model metadata lacks {missing} (written by tcp {version}; tcp {tcp.__version__} needs "
            f"{list(REQUIRED_META) + [contracts.META_CALIBRATION]}); retrain the model with this tcp",
        )
    return model, meta


def _model_calibration(meta, path) -> Calibration:
    """The camera calibration the model file ``path`` carries in its metadata ``meta``."""
    if not meta.get(contracts.META_CALIBRATION):
        raise InputError(
            path,
            f"the model carries no camera calibration (metadata key {contracts.META_CALIBRATION!r}): the ROIs "
            "cannot be placed in the image; retrain with this tcp or pass the camera's "
            "calibration (Predictor.load(..., calibration=...), tcp predict --calibration run.yaml)",
        )
    return Calibration.from_dict(meta[contracts.META_CALIBRATION], source=f"{path} (calibration)")


def _check_feature_width(model, meta, descriptor_dim: int, speed_input, path) -> None:
    """Check that the model's regressor takes the features its saved descriptor (``descriptor_dim`` wide),
    combination (metadata ``meta``) and speed input give, and that a speed input is its last feature."""
    n_feat = _n_features(model.regressors["pooled"])
    want = contracts.combined_width(descriptor_dim, meta[contracts.META_COMBINE]) + (speed_input is not None)
    if n_feat is not None and n_feat != want:
        with_speed = " with the speed" if speed_input is not None else ""
        raise InputError(
            path,
            f"the regressor takes {n_feat} features but the saved descriptor gives "
            f"{want}{with_speed}; the model file is inconsistent",
        )
    names = meta.get(contracts.META_FEATURE_NAMES)
    if speed_input is not None and isinstance(names, list) and names and names[-1] != SPEED_FEATURE:
        raise InputError(
            path,
            f"the model records a speed input but its last feature is {names[-1]!r}, not "
            f"{SPEED_FEATURE!r}; the model file is inconsistent",
        )


def _check_rois_inside(roi, calibration, robot, path) -> None:
    """InputError when the ROI stage's polygons (camera and robot only, the same for every frame) leave the image."""
    try:
        uv = np.asarray(roi.polygons(calibration, robot), dtype=np.float64).reshape(-1, 2)
    except ConfigError as e:  # a bound on the patch for this robot (tcp.core.limits): name the model file
        raise InputError(path, str(e)) from None
    W, H = calibration.width, calibration.height
    if not (np.all(np.isfinite(uv)) and np.all((uv >= 0) & (uv <= [W - 1, H - 1]))):
        raise InputError(
            path,
            f"the camera calibration and robot geometry place the ROIs outside the {W} x {H} image "
            f"(corners {np.round(uv, 1).tolist()}); every frame would be skipped",
        )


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
