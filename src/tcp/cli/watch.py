"""``tcp watch``: a run log or bag replayed through the streaming engine into a live Foxglove view and/or a
ROS 2 MCAP recording, no ROS needed (:mod:`tcp.online.watch`)."""

from __future__ import annotations

import argparse


def _port(text: str) -> int:
    value = int(text)
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be in 0..65535 (0: a free port), got {value}")
    return value


def _positive(text: str) -> float:
    value = float(text)
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def watch(argv):
    # deferred: torch and GPyTorch (the model), the Foxglove SDK and rosbags, for `tcp watch` only
    from tcp.online.watch import watch as watch_run

    p = argparse.ArgumentParser(
        prog="tcp watch",
        description="Replay a run log or a ROS bag (ROS 1 or 2) through the streaming engine, as a robot would "
        "stream it: a live view in Foxglove (a WebSocket server on 127.0.0.1) and/or a recording of the outputs "
        "as a ROS 2 bag (MCAP) that ros2 bag play, Foxglove and rosbags read.",
    )
    p.add_argument(
        "input", metavar="BAG_OR_FOLDER", help="a run-log folder (run.yaml), a .bag file or a ROS 2 bag folder"
    )
    p.add_argument("--model", required=True, metavar="M", help="the model: a model.npz, an MLflow run id or URI")
    p.add_argument(
        "--port", type=_port, default=None, metavar="P", help="serve the live view on this port (0: a free one)"
    )
    p.add_argument(
        "--host", default="127.0.0.1", help="address of the live view (default: 127.0.0.1, this machine only)"
    )
    p.add_argument("--record", default=None, metavar="OUT_DIR", help="record the outputs to this new ROS 2 bag folder")
    p.add_argument("--overwrite", action="store_true", help="replace a recording an earlier tcp watch wrote at OUT_DIR")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument(
        "--rate", type=_positive, default=1.0, metavar="R", help="replay at R times the run's pace (default 1)"
    )
    pace.add_argument(
        "--as-fast-as-possible",
        action="store_true",
        help="each frame computed before the next is submitted: nothing dropped, tcp predict's numbers",
    )
    p.add_argument(
        "--wait-for-client",
        type=float,
        default=0.0,
        metavar="S",
        help="with --port: wait up to S seconds for Foxglove to subscribe before replaying",
    )
    a = p.parse_args(argv)
    if a.port is None and a.record is None:
        p.error("nothing to do: give --port P (a live view) and/or --record OUT_DIR")
    watch_run(
        a.input,
        a.model,
        port=a.port,
        record=a.record,
        rate=None if a.as_fast_as_possible else a.rate,
        overwrite=a.overwrite,
        host=a.host,
        wait_for_client=a.wait_for_client,
    )
