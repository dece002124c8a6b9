"""Online prediction's public API and the ``tcp predict`` command (issue 7).

The API: :class:`~tcp.online.predictor.Predictor` (a trained model's stages and regressor, one image at a
time or a whole image, folder, run log or bag), its results :class:`~tcp.online.results.FramePrediction`,
:class:`~tcp.online.results.Skipped` and :class:`~tcp.online.results.PathPrediction`, and
:func:`~tcp.online.model_file.resolve_model`; the old path ``tcp.predict`` (:mod:`tcp.compat`) gives this
module, so saved scripts (``from tcp.predict import Predictor``) keep working.

>>> from tcp.online.predict import Predictor
>>> frame = Predictor.load("outputs/runs/latest/model.npz")(image_rgb)

The command: its options (:func:`parser`; ``tcp predict --model FILE INPUT [--out predictions.csv|.json]
[--overlay DIR] [--costmap DIR]``) and the work below them (:func:`run`): load the model, predict every
frame of the input, write the overlays, the predictions file (or CSV on stdout) and the costmap.
:func:`main` turns a TcpError into one line ``tcp predict: error: ...`` and exit code 1.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tcp.core.errors import InputError, TcpError
from tcp.online import costmap
from tcp.online.bagopts import parse_bag_options
from tcp.online.outputs import MANIFEST, OutputFiles, check_output_suffix, write_csv, write_predictions
from tcp.online.overlay import draw_overlay, overlay_file_name, overlay_name, write_image_atomic
from tcp.online.model_file import resolve_model
from tcp.online.predictor import Predictor
from tcp.online.results import FramePrediction, PathPrediction, Skipped
from tcp.robot.camera import Calibration

__all__ = ["Predictor", "FramePrediction", "PathPrediction", "Skipped", "main", "resolve_model", "parser", "run"]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="tcp predict",
        description="Predict the traversability cost (TNUD label and per wheel-track ROI mean, std, 5/95% quantiles) "
        "for an image, a folder of images, a run-log folder or a ROS bag, with the stages the model was "
        "trained with.",
    )
    _add_source_options(p)
    _add_output_options(p)
    _add_costmap_options(p)
    _add_camera_and_bag_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _add_source_options(p: argparse.ArgumentParser) -> None:
    """What to predict, and with which model."""
    p.add_argument(
        "input",
        type=Path,
        help="an image, a folder of images, a run-log folder (with run.yaml), or a ROS bag "
        "(a ROS 1 .bag file or a ROS 2 bag folder, with its tcp_extrinsics.yaml)",
    )
    p.add_argument(
        "--model", required=True, help="model.npz, an MLflow run id, or an artifact URI (runs:/<id>/model.npz)"
    )
    p.add_argument(
        "--tracking-uri",
        default=None,
        help="MLflow store for run ids (default $MLFLOW_TRACKING_URI, else sqlite:///<CWD>/outputs/mlflow.db)",
    )


def _add_output_options(p: argparse.ArgumentParser) -> None:
    """Where the predictions and overlays go, and what may be replaced there."""
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="predictions file: .csv (one row per ROI) or .json (default: CSV on stdout)",
    )
    p.add_argument(
        "--overlay",
        type=Path,
        default=None,
        metavar="DIR",
        help="write each frame with its ROIs coloured by predicted cost: <frame id>.png for a run log or bag, "
        "else the image's name plus .png (a.jpg -> a.jpg.png)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help=f"replace files of --out and --overlay that tcp predict did not write; without it such a file is "
        f"refused before anything is predicted. tcp predict knows what it wrote from the list {MANIFEST} it "
        "keeps in each folder it writes into, and replaces those files freely",
    )


def _add_costmap_options(p: argparse.ArgumentParser) -> None:
    """The costmap, and the cost scale of overlays and costmaps."""
    p.add_argument(
        "--costmap",
        type=Path,
        default=None,
        metavar="DIR",
        help="run logs and bags: write a metric costmap (PNG + ROS map_server YAML/PGM)",
    )
    p.add_argument("--resolution", type=float, default=0.05, help="costmap cell size in metres (default 0.05)")
    p.add_argument(
        "--cost-range",
        type=float,
        nargs=2,
        default=None,
        metavar=("LO", "HI"),
        help="colour/occupancy scale of overlays and costmaps (default: the training targets' range)",
    )


def _add_camera_and_bag_options(p: argparse.ArgumentParser) -> None:
    """The planned speed, the camera, and how ROS bags are read."""
    p.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="M/S",
        help="the planned speed (m/s) to predict the cost at: required by a model trained with "
        "features.speed=true, refused by one trained without; a speed outside the training speeds is "
        "predicted and flagged (column speed_extrapolation)",
    )
    p.add_argument(
        "--calibration", type=Path, default=None, help="a run.yaml whose camera replaces the model's calibration"
    )
    p.add_argument(
        "--bag-config",
        type=Path,
        default=None,
        metavar="FILE",
        help="ROS bags: a YAML file of bag options (the fields of data.bag), or a training run's config.yaml "
        "(default: the options the model was trained with, else the defaults)",
    )
    p.add_argument(
        "--bag",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="ROS bags: one bag option over --bag-config, e.g. --bag imu_axis=x --bag topics.image=/cam/image "
        "(repeatable)",
    )


def main(argv=None) -> int:
    """``tcp predict``: returns 0 when at least one frame was predicted, 1 on an error (printed, no traceback)."""
    args = parser().parse_args(argv)
    try:
        return run(args)
    except TcpError as e:
        print(f"tcp predict: error: {e}", file=sys.stderr)
        return 1


def run(args) -> int:
    """The work of ``tcp predict`` for parsed ``args`` (:func:`parser`); raises TcpError on a bad input."""
    outputs = OutputFiles(overwrite=args.overwrite)
    if args.out is not None:
        check_output_suffix(args.out)
        outputs.claim(args.out)
    costmap.check_resolution(args.resolution, "--resolution")  # the finest cell refused before any frame is predicted
    calibration = None
    if args.calibration is not None:
        calibration = _calibration_from(args.calibration)
    bag = parse_bag_options(args.bag, args.bag_config)
    predictor = Predictor.load(args.model, tracking_uri=args.tracking_uri, calibration=calibration, bag=bag)
    speed, extrapolation = predictor.check_speed(args.speed, option="--speed")
    if extrapolation:
        lo, hi = predictor.speed_input.low, predictor.speed_input.high
        print(
            f"tcp predict: --speed {speed:g} m/s lies outside the training speeds {lo:.3g}-{hi:.3g} m/s: "
            "predicted as an extrapolation (column speed_extrapolation)",
            file=sys.stderr,
        )
    cost_range = tuple(args.cost_range) if args.cost_range else predictor.cost_range
    if cost_range[1] <= cost_range[0]:
        raise InputError("--cost-range", f"HI must exceed LO, got {cost_range}")
    resolved = predictor._items(args.input)
    kind, items, run = resolved
    if args.costmap is not None and run is None:
        raise InputError(
            args.input, "--costmap needs a run-log folder (with run.yaml and odometry) or a ROS bag as INPUT"
        )
    if args.overlay is not None:
        for file, frame_id in items:  # every overlay checked before the first frame is predicted
            outputs.claim(args.overlay / overlay_file_name(file, frame_id))
    try:
        result = _predict_and_write(args, predictor, resolved, speed, cost_range, outputs)
    except BaseException:
        _record_quietly(outputs)  # what was written before the failure is tcp's, and listed as such
        raise
    outputs.record()
    print(result.summary(), file=sys.stderr)
    if predictor.notes:
        print(f"descriptor notes: {dict(predictor.notes)}", file=sys.stderr)
    return 0


def _predict_and_write(args, predictor, resolved, speed, cost_range, outputs) -> PathPrediction:
    """Predict every frame of ``resolved`` (overlays written as they come), then the predictions and the costmap."""
    kind, _, run = resolved
    result = PathPrediction(input=str(args.input), kind=kind, run=run)
    progress = not args.no_progress and kind != "image"
    for item, image in predictor._iter_items(args.input, resolved, progress=progress, speed=speed):
        if isinstance(item, Skipped):
            result.skipped.append(item)
            print(f"tcp predict: skipped {item.source}: {item.reason}", file=sys.stderr)
            continue
        result.frames.append(item)
        if args.overlay is not None:
            outputs.wrote(write_image_atomic(args.overlay / overlay_name(item), draw_overlay(image, item, cost_range)))
    if not result.frames:
        first = result.skipped[0] if result.skipped else None
        raise InputError(
            args.input,
            f"no frame could be predicted: {len(result.skipped)} skipped {result.skip_counts}"
            + (f"; first: {first.detail}" if first else ""),
        )
    if args.out is None:
        write_csv(sys.stdout, result)
    else:
        outputs.wrote(write_predictions(args.out, result, predictor.source))
        print(f"wrote {args.out}", file=sys.stderr)
    if args.costmap is not None and run is not None:  # run() refused --costmap without a run log or bag
        roi = predictor.stages["roi"]
        paths = costmap.write_run_costmap(
            args.costmap,
            result,
            roi.ground_interval(run.calibration),
            run.robot,
            resolution=args.resolution,
            cost_range=cost_range,
        )
        print(f"wrote {', '.join(str(p) for p in paths.values())}", file=sys.stderr)
    return result


def _record_quietly(outputs: OutputFiles) -> None:
    """Record what was written, after a failure: a failure to record then does not hide the first one."""
    try:
        outputs.record()
    except (TcpError, OSError):
        pass  # the error on its way out names the real cause


def _calibration_from(path):
    import yaml

    path = Path(path)
    if path.is_dir():
        path = path / "run.yaml"
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise InputError(
            path, f"cannot read the calibration ({e}); expected a run.yaml with a 'camera' section"
        ) from None
    if not isinstance(doc, dict) or "camera" not in doc:
        raise InputError(path, "expected a run.yaml with a 'camera' section")
    return Calibration.from_dict(doc["camera"], source=path)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
