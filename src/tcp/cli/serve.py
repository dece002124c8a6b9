"""``tcp serve``: a logged pyfunc model over HTTP, as ``mlflow models serve`` serves it, with a request size
bound (:func:`tcp.online.serving.serve`)."""

from __future__ import annotations

import argparse
import os


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def serve(argv):
    # deferred: MLflow, uvicorn, torch and GPyTorch, for `tcp serve` only
    from tcp.online.serving import MAX_BODY_BYTES, serve as serve_model

    p = argparse.ArgumentParser(
        prog="tcp serve",
        description="Serve a logged tcp model (MLflow pyfunc) over HTTP: POST /invocations and GET /ping answer as "
        "`mlflow models serve` does; a request body above --max-body-bytes is answered 413 before it is read.",
    )
    p.add_argument(
        "--model",
        required=True,
        metavar="URI",
        help="the pyfunc model: runs:/<run id>/model, models:/<name>/<version> or a local model folder",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: 127.0.0.1, this machine only)")
    p.add_argument("--port", type=_positive_int, default=5000, help="port (default: 5000, as mlflow models serve)")
    p.add_argument(
        "--max-body-bytes",
        type=_positive_int,
        default=MAX_BODY_BYTES,
        metavar="B",
        help=f"largest request body read, in bytes (default: {MAX_BODY_BYTES}, 20 MiB)",
    )
    p.add_argument(
        "--tracking-uri",
        default=None,
        help="MLflow tracking URI for runs:/ and models:/ (default: $MLFLOW_TRACKING_URI)",
    )
    a = p.parse_args(argv)
    if a.tracking_uri is not None:
        os.environ["MLFLOW_TRACKING_URI"] = a.tracking_uri
    serve_model(a.model, host=a.host, port=a.port, max_body_bytes=a.max_body_bytes)
