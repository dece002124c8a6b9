"""Serving a trained model over HTTP: an MLflow pyfunc model around :class:`tcp.online.predict.Predictor` (issue 7).

A training run logs its ``model.npz`` as an MLflow *models-from-code* pyfunc model named ``model``
(:func:`log_pyfunc_model`; ``JobRun.log_pyfunc_model`` in :mod:`tcp.reporting.tracking`), so that::

    MLFLOW_TRACKING_URI=sqlite:///outputs/mlflow.db \\
        mlflow models serve -m runs:/<run id>/model --env-manager local --host 127.0.0.1 --port 5001

answers prediction requests, and ``mlflow.pyfunc.load_model("runs:/<run id>/model")`` gives the same model
in-process. The model's code is the three-line file :data:`MODEL_CODE` (it imports :class:`TcpCostModel`
from the installed tcp and calls ``mlflow.models.set_model``); the fitted model is the artifact ``model``
(``model.npz``), loaded by :meth:`TcpCostModel.load_context` with :meth:`tcp.online.predict.Predictor.load` -- the
same stages and the same per-frame code path as ``tcp predict``, so the numbers are the same.

Request (``POST /invocations``, ``Content-Type: application/json``)::

    {"dataframe_split": {"columns": ["image", "frame_id"], "data": [["<base64 JPEG/PNG>", 17], ...]}}

one row per frame: ``image`` the base64-encoded bytes of a JPEG or PNG file taken by the model's camera
(its calibration's size, checked from the file's header before it is decoded; a ``data:image/...;base64,``
prefix is accepted), ``frame_id`` optional, ``speed`` the planned speed in m/s (issue 17: required in
every row by a model trained with ``features.speed=true``; a speed-blind model refuses a row that gives one,
as ``tcp predict --speed`` does: :mod:`tcp.model.speed`; ``"columns": ["image", "frame_id", "speed"]``). The
answer (``{"predictions": [...]}``) has one record per ROI, left then right for each frame, with the fields
``tcp predict`` writes: :data:`OUTPUT_COLUMNS` (``row`` is the request row; ``frame_id`` the one sent, or
null; ``speed`` the row's planned speed and ``speed_extrapolation`` whether it lies outside the model's
training speeds, both null for a speed-blind model). A request with a row that is not base64, not a
decodable image, of the wrong size, whose ROIs leave the image, or whose speed is missing, unwanted or not
a speed > 0, is answered 400 with a message naming the row and what was wrong (no traceback); no row of
it is predicted.

The model runs in the serving environment as is (``--env-manager local``): tcp must be installed there;
nothing is created or installed and nothing is fetched (set ``MLFLOW_DISABLE_TELEMETRY=true`` to keep MLflow 3
from sending its usage telemetry, as the tests do).
Its ``requirements.txt`` names this tcp and MLflow for the record; tcp is not on PyPI, so the
``virtualenv``/``uv``/``conda`` environment managers cannot rebuild it.
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import os
import tempfile
import threading
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

# not mlflow.pyfunc.PythonModel: mlflow binds its attribute pyfunc to a LazyLoader, opaque to type checkers
from mlflow.pyfunc import PythonModel

import tcp
from tcp.core.cachekey import installed_distributions, sha256_file
from tcp.core.errors import FrameError, InputError, TcpError
from tcp.data.images import MAX_IMAGE_PIXELS, PNG_SIGNATURE, check_pixels, decode_declared, image_size  # noqa: F401 (re-exported)
from tcp.online import model_file, predictor  # looked up at call time (tests may spy on them)

MODEL_NAME = "model"
"""Name of the logged model: ``runs:/<run id>/model``."""
ARTIFACT = "model"
"""Key of ``model.npz`` in the pyfunc model's artifacts (``context.artifacts``)."""
IMAGE_COLUMN = "image"
FRAME_ID_COLUMN = "frame_id"
SPEED_COLUMN = "speed"
OUTPUT_COLUMNS = (
    "row",
    "frame_id",
    "side",
    "non_uniform",
    "mean",
    "std",
    "std_f",
    "q05",
    "q95",
    "speed",
    "speed_extrapolation",
)
CODE_FILE = "tcp_cost_model.py"
MODEL_CODE = '''\
"""MLflow models-from-code entry point of a tcp traversability-cost model (written by tcp.online.serving)."""
import mlflow

from tcp.online.serving import TcpCostModel

mlflow.models.set_model(TcpCostModel())
'''

LEGACY_MODEL_CODES = (
    '''\
"""MLflow models-from-code entry point of a tcp traversability-cost model (written by tcp.serving)."""
import mlflow

from tcp.serving import TcpCostModel

mlflow.models.set_model(TcpCostModel())
''',
)
"""The code files earlier tcp versions logged, byte for byte: before the package move (tcp < the
``tcp.online`` layout) the file imported ``tcp.serving.TcpCostModel``, which the old path ``tcp.serving`` (:mod:`tcp.compat`) still
provides. A model logged with one of them loads and predicts as it did."""


# ---- the pyfunc model ------------------------------------------------------------------------------


class TcpCostModel(PythonModel):
    """Pyfunc model: a DataFrame of base64 images (column ``image``, optional ``frame_id``) in, one row per ROI out.

    ``load_context`` loads :class:`tcp.online.predict.Predictor` from the artifact ``model`` (``model.npz``).
    ``predict`` raises ``MlflowException`` (INVALID_PARAMETER_VALUE, HTTP 400 when served) for a bad row.
    """

    def __init__(self, predictor=None):
        self.predictor = predictor
        self._lock = threading.Lock()  # the server predicts on worker threads; a Predictor is not thread-safe

    def load_context(self, context):
        model_npz = context.artifacts[ARTIFACT]
        verify_logged_model(model_npz, getattr(context, "model_config", None))
        self.predictor = load_predictor(model_npz)

    def predict(self, context, model_input: pd.DataFrame, params: dict | None = None) -> pd.DataFrame:
        from mlflow.exceptions import MlflowException

        if self.predictor is None:
            raise MlflowException("the tcp model has no predictor: load it with mlflow.pyfunc.load_model")
        try:
            with self._lock:
                return predict_table(self.predictor, model_input)
        except TcpError as e:
            raise MlflowException.invalid_parameter_value(str(e)) from None


def code_sha256(code: str = MODEL_CODE) -> str:
    """Hex SHA-256 of a code file's text: by default :data:`MODEL_CODE`, the one this tcp logs with every
    pyfunc model."""
    import hashlib

    return hashlib.sha256(code.encode()).hexdigest()


def verify_logged_model(model_npz, model_config: dict | None = None) -> None:
    """Refuse a logged pyfunc model whose code file or ``model.npz`` is not what was logged.

    Called by :meth:`TcpCostModel.load_context`, which MLflow runs *after* it has executed the model's code
    file: the code file on disk must be byte for byte the :data:`MODEL_CODE` of the installed tcp, or one of the
    :data:`LEGACY_MODEL_CODES` an earlier tcp logged (a model
    logged by another tcp, or a code file edited since, is refused; what an edited file did when MLflow ran
    it cannot be undone here). Where the model records them (``model_config``, written by
    :func:`log_pyfunc_model`), ``model.npz`` must have the SHA-256 recorded at log time.

    Parameters
    ----------
    model_npz : str or Path
        ``context.artifacts["model"]``: the model file inside the downloaded MLflow model folder.
    model_config : dict, optional
        ``context.model_config``.

    Raises
    ------
    tcp.core.errors.InputError
        One line naming the file, both hashes and what to do.
    """
    from mlflow.models import Model

    model_npz = Path(model_npz)
    folder = next((p for p in model_npz.parents if (p / "MLmodel").is_file()), None)
    if folder is None:
        raise InputError(model_npz, "no MLmodel file above the model's artifact: not an MLflow model folder")
    flavor = Model.load(str(folder)).flavors.get("python_function", {})
    code = folder / Path(str(flavor.get("model_code_path", CODE_FILE))).name
    if not code.is_file():
        raise InputError(code, "the model's code file is missing")
    have, want = sha256_file(code), code_sha256()
    config = dict(model_config or {})
    if have != want and have not in {code_sha256(c) for c in LEGACY_MODEL_CODES}:
        raise InputError(
            code,
            f"the model's code file has SHA-256 {have}, not {want} (the file tcp {tcp.__version__} "
            f"logs; the model was logged by tcp {config.get('tcp_version', '?')}); it was edited or "
            "logged by another tcp: re-log the model, or predict from its model.npz with `tcp predict`",
        )
    recorded = config.get("model_sha256")
    if recorded is not None and sha256_file(model_npz) != recorded:
        raise InputError(
            model_npz,
            f"SHA-256 {sha256_file(model_npz)} differs from {recorded}, recorded when the model "
            "was logged: the file was replaced or damaged in the artifact store",
        )


def load_predictor(model_npz):
    """The :class:`tcp.online.predict.Predictor` of a model file (the pyfunc's ``load_context``)."""
    return predictor.Predictor.load(model_npz)


def decode_image(
    value, where="image", expected_size: tuple[int, int] | None = None, max_pixels: int | None = None
) -> np.ndarray:
    """RGB uint8 image from base64 text (or raw bytes) of a JPEG/PNG file; InputError naming ``where`` otherwise.

    The size the file declares (:func:`tcp.data.images.image_size`) is checked before anything is decoded:
    against ``expected_size`` ``(width, height)`` when given (the model camera's), and against ``max_pixels``
    (default :func:`tcp.data.images.pixel_limit`, :data:`MAX_IMAGE_PIXELS`); so a small file claiming a huge
    image costs nothing. Decoding is :func:`tcp.data.images.decode_declared`, as for every image tcp reads.
    """
    if isinstance(value, (bytes, bytearray, memoryview)):
        data = bytes(value)
    elif isinstance(value, str):
        text = value.strip()
        if text.startswith("data:") and "," in text:  # data:image/jpeg;base64,....
            text = text.split(",", 1)[1]
        try:
            data = base64.b64decode(text, validate=True)
        except (binascii.Error, ValueError) as e:
            raise InputError(
                where,
                f"column {IMAGE_COLUMN!r} is not valid base64 ({e}); expected the base64-encoded "
                "bytes of a JPEG or PNG file",
            ) from None
    else:
        missing = value is None or (isinstance(value, float) and np.isnan(value))
        got = "nothing" if missing else f"a {type(value).__name__}"
        raise InputError(
            where, f"column {IMAGE_COLUMN!r} holds {got}; expected the base64-encoded bytes of a JPEG or PNG file"
        )
    described = f"column {IMAGE_COLUMN!r} decodes from base64 to {len(data)} bytes"
    size = image_size(data)
    if size is None:
        raise InputError(where, f"cannot decode image: {described} that do not start with a JPEG or PNG header")
    width, height = size
    if expected_size is not None and (width, height) != tuple(expected_size):
        raise InputError(
            where,
            f"wrong image size: the image is {width} x {height} pixels but this model's camera takes "
            f"{expected_size[0]} x {expected_size[1]} images",
        )
    check_pixels(size, where, max_pixels)
    return decode_declared(data, size, where, described)


def encode_image(path_or_bytes) -> str:
    """Base64 text of an image file (a path) or of encoded image bytes: the ``image`` value of a request."""
    data = path_or_bytes if isinstance(path_or_bytes, (bytes, bytearray)) else Path(path_or_bytes).read_bytes()
    return base64.b64encode(bytes(data)).decode("ascii")


def _frame_id(value, where):
    if value is None or (isinstance(value, float) and np.isnan(value)) or value is pd.NA:
        return None
    try:
        f = float(value)
        if f.is_integer():
            return int(f)
    except (TypeError, ValueError):
        pass
    raise InputError(where, f"column {FRAME_ID_COLUMN!r} must be an integer, got {value!r}")


def _speed(value):
    """A request row's planned speed: None where the cell is empty (null / NaN), else the value as sent
    (checked by :meth:`tcp.online.predict.Predictor.check_speed`)."""
    if value is None or value is pd.NA or (isinstance(value, float) and np.isnan(value)):
        return None
    return value.item() if isinstance(value, np.generic) else value


def predict_table(predictor, model_input) -> pd.DataFrame:
    """One row per ROI (:data:`OUTPUT_COLUMNS`) for each image row of ``model_input``.

    ``model_input``: a DataFrame (or a mapping of columns, or a list of records) with column ``image`` and
    optionally ``frame_id`` and ``speed`` (m/s; every row's, for a speed-aware model). Raises InputError (or
    FrameError) naming the first bad row; every row's speed is checked before any image is decoded.
    """
    if isinstance(model_input, dict):
        model_input = pd.DataFrame(model_input)
    elif isinstance(model_input, list):
        model_input = pd.DataFrame.from_records(model_input)
    if not isinstance(model_input, pd.DataFrame):
        raise InputError("request", f"expected a table with column {IMAGE_COLUMN!r}, got {type(model_input).__name__}")
    if IMAGE_COLUMN not in model_input.columns:
        raise InputError(
            "request",
            f"no column {IMAGE_COLUMN!r} (base64-encoded JPEG/PNG bytes); got columns "
            f"{[str(c) for c in model_input.columns]}",
        )
    if len(model_input) == 0:
        raise InputError("request", "no rows; expected one row per image")
    has_id = FRAME_ID_COLUMN in model_input.columns
    records = model_input.to_dict(orient="records")
    option = f"column {SPEED_COLUMN!r}"
    speeds = [
        predictor.check_speed(_speed(rec.get(SPEED_COLUMN)), option, f"request row {i}")[0]
        for i, rec in enumerate(records)
    ]
    rows = []
    for i, rec in enumerate(records):
        where = f"request row {i}"
        fid = _frame_id(rec.get(FRAME_ID_COLUMN), where) if has_id else None
        if fid is not None:
            where += f" (frame_id {fid})"
        cal = predictor.calibration
        image = decode_image(rec.get(IMAGE_COLUMN), where, expected_size=(cal.width, cal.height))
        if image.shape[:2] != (cal.height, cal.width):
            raise InputError(
                where,
                f"wrong image size: the image is {image.shape[1]} x {image.shape[0]} pixels but this "
                f"model's camera takes {cal.width} x {cal.height} images",
            )
        try:
            frame = predictor(image, frame_id=fid, source=where, speed=speeds[i])
        except FrameError as e:  # "frame <where>: roi_outside_image (...)"
            raise InputError(where, str(e).split(": ", 1)[-1]) from None
        for r in frame.rows():
            rows.append(
                {
                    "row": i,
                    "frame_id": fid,
                    **{k: r[k] for k in OUTPUT_COLUMNS[2:-2]},
                    "speed": frame.speed,
                    "speed_extrapolation": frame.speed_extrapolation,
                }
            )
    out = pd.DataFrame(rows, columns=list(OUTPUT_COLUMNS))
    for col in ("frame_id", "speed", "speed_extrapolation"):
        out[col] = out[col].astype(object).where(out[col].notna(), None)
    return out


# ---- logging ---------------------------------------------------------------------------------------


def signature():
    """Input: ``image`` (string, base64), optional ``frame_id`` (long) and ``speed`` (double, m/s). Output:
    :data:`OUTPUT_COLUMNS` (``frame_id``, ``speed``, ``speed_extrapolation`` may be null)."""
    from mlflow.models import ModelSignature
    from mlflow.types import ColSpec, Schema

    inputs = Schema(
        [
            ColSpec("string", IMAGE_COLUMN),
            ColSpec("long", FRAME_ID_COLUMN, required=False),
            ColSpec("double", SPEED_COLUMN, required=False),
        ]
    )
    types = {
        "row": "long",
        "frame_id": "long",
        "side": "string",
        "non_uniform": "boolean",
        "speed_extrapolation": "boolean",
    }
    optional = ("frame_id", "speed", "speed_extrapolation")
    outputs = Schema([ColSpec(types.get(c, "double"), c, required=c not in optional) for c in OUTPUT_COLUMNS])
    return ModelSignature(inputs=inputs, outputs=outputs)


def pip_requirements() -> list[str]:
    """What the model needs, for the record: this tcp (with its own dependencies) and MLflow."""
    import mlflow

    return [f"tcp=={tcp.__version__}", f"mlflow=={mlflow.__version__}"]


@contextlib.contextmanager
def _no_uv_project():
    """MLflow copies a uv project of the CWD (uv.lock, pyproject.toml) into the model unless told not to;
    and it draws a download progress bar on stderr while logging, which a training log does not need."""
    keys = ("MLFLOW_UV_AUTO_DETECT", "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR")
    old = {k: os.environ.get(k) for k in keys}
    for k in keys:
        if old[k] is None:
            os.environ[k] = "false"
    try:
        yield
    finally:
        for k in keys:
            if old[k] is None:
                os.environ.pop(k, None)


def _hand_mlflow_the_distribution_map() -> bool:
    """Give MLflow tcp's remembered map of import names to distributions before it logs a model.

    Logging a model, MLflow checks its requirements against the environment
    (``mlflow.utils.requirements_utils.warn_dependency_requirement_mismatches``) through a map of every installed
    distribution's top-level names that it builds once per process with ``packages_distributions()``, reading the
    file list of every distribution: about 1 s of each ``tcp train`` on the 2-core AMD EPYC VM. tcp keeps the same
    map on disk (:func:`tcp.core.cachekey.installed_distributions`, which the cache keys of the run have already
    read). MLflow's own initialisation of its map runs here with that map for ``packages_distributions()``, and
    adds its own entries to it as it would otherwise. Only a speed-up: where MLflow's map is already built, or its
    module is not laid out as expected, nothing is done and MLflow builds its map itself.

    Returns
    -------
    bool
        Whether MLflow's map was initialised from tcp's.
    """
    from mlflow.utils import requirements_utils as ru

    init = getattr(ru, "_init_modules_to_packages_map", None)
    real = getattr(ru, "importlib_metadata", None)
    if not callable(init) or real is None or getattr(ru, "_MODULES_TO_PACKAGES", False) is not None:
        return False
    known = {k: list(v) for k, v in installed_distributions().items()}

    class _Remembered:
        """``importlib_metadata`` whose ``packages_distributions()`` is tcp's map; the rest is the module's."""

        def packages_distributions(self):
            return known

        def __getattr__(self, attr):
            return getattr(real, attr)

    ru.importlib_metadata = _Remembered()  # type: ignore[assignment]  # a stand-in for the module, for this call
    try:
        init()
    finally:
        ru.importlib_metadata = real
    return True


def log_pyfunc_model(model_npz, run_id: str | None = None, name: str = MODEL_NAME):
    """Log ``model.npz`` as the pyfunc model ``runs:/<run id>/<name>`` (models from code).

    Parameters
    ----------
    model_npz : str or Path
        The model file ``tcp train`` writes (checked to be one before anything is logged).
    run_id : str, optional
        The run to log into; default the active MLflow run.
    name : str
        The model's name in the run (``runs:/<run id>/<name>``).

    Returns
    -------
    mlflow.models.model.ModelInfo

    Raises
    ------
    InputError
        ``model_npz`` is not a tcp model file.
    RuntimeError
        No run given and none active.
    """
    import mlflow
    from mlflow.models import Model

    path = Path(model_npz).resolve()
    if not path.is_file():
        raise InputError(path, "no such model file")
    model_file.read_model_document(path)
    if run_id is None:
        active = mlflow.active_run()
        if active is None:
            raise RuntimeError("log_pyfunc_model: no active MLflow run; start one or pass run_id")
        run_id = active.info.run_id
    _hand_mlflow_the_distribution_map()  # MLflow's requirement check without its 1 s scan of the installed files
    with tempfile.TemporaryDirectory(prefix="tcp-pyfunc-") as tmp, _no_uv_project(), warnings.catch_warnings():
        # a frame is ~1 MB of base64: no input example is stored, the signature says what the model takes
        warnings.filterwarnings("ignore", message=".*input example was not provided.*")
        code = Path(tmp) / CODE_FILE
        code.write_text(MODEL_CODE)
        # mlflow.pyfunc.log_model without its run_id limitation: the same call it makes
        config = {"tcp_version": tcp.__version__, "code_sha256": code_sha256(), "model_sha256": sha256_file(path)}
        return Model.log(
            artifact_path=None,
            name=name,
            flavor=mlflow.pyfunc,
            run_id=run_id,
            python_model=str(code),
            artifacts={ARTIFACT: str(path)},
            model_config=config,
            signature=signature(),
            pip_requirements=pip_requirements(),
            flavor_name="pyfunc.ModelFromCode",
        )


# ---- serving with a request size bound: `tcp serve` ---------------------------------------------------

MAX_BODY_BYTES = 20 * 2**20
"""The largest request body ``tcp serve`` reads (20 MiB, about 20 frames of 1920 x 1080 JPEG as base64);
``tcp serve --max-body-bytes`` sets another."""


class BodyLimit:
    """ASGI middleware: a request whose body is larger than ``max_body_bytes`` is answered 413 before the app
    (MLflow's scoring app) parses any of it.

    A ``Content-Length`` above the limit is answered at once, nothing of the body read. A body without one
    (``Transfer-Encoding: chunked``) is read as it arrives and answered 413 as soon as the bytes read pass the
    limit; a body within the limit is handed to the app as one message. The answer is MLflow's error document
    (``{"error_code": ..., "message": ...}``) and closes the connection.
    """

    def __init__(self, app, max_body_bytes: int = MAX_BODY_BYTES):
        if int(max_body_bytes) <= 0:
            raise ValueError(f"max_body_bytes must be > 0, got {max_body_bytes}")
        self.app, self.max_body_bytes = app, int(max_body_bytes)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = {k.lower(): v for k, v in scope.get("headers", ())}
        announced = headers.get(b"content-length")
        if announced is not None:
            try:
                length = int(announced)
            except ValueError:
                return await self._refuse(
                    send,
                    400,
                    "BAD_REQUEST",
                    f"Content-Length {announced.decode(errors='replace')!r} is not a number of bytes",
                )
            if length > self.max_body_bytes:
                return await self._refuse(
                    send,
                    413,
                    "REQUEST_LIMIT_EXCEEDED",
                    f"the request body of {length} bytes is larger than this server takes: at most "
                    f"{self.max_body_bytes} bytes (tcp serve --max-body-bytes)",
                )
        chunks, size, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body_bytes:
                chunks.clear()
                return await self._refuse(
                    send,
                    413,
                    "REQUEST_LIMIT_EXCEEDED",
                    f"the request body is larger than this server takes: more than "
                    f"{self.max_body_bytes} bytes were sent (tcp serve --max-body-bytes)",
                )
            chunks.append(chunk)
            more = message.get("more_body", False)
        body = b"".join(chunks)
        chunks.clear()
        replayed = False

        async def replay():
            nonlocal replayed, body
            if replayed:
                return await receive()  # the client's disconnect, when it comes
            replayed, message = True, {"type": "http.request", "body": body, "more_body": False}
            body = b""
            return message

        return await self.app(scope, replay, send)

    @staticmethod
    async def _refuse(send, status: int, code: str, message: str):
        import json

        content = json.dumps({"error_code": code, "message": message}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": status,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(content)).encode()),
                    (b"connection", b"close"),
                ],
            }
        )
        await send({"type": "http.response.body", "body": content})


def scoring_app(model_uri: str, max_body_bytes: int = MAX_BODY_BYTES):
    """The ASGI app ``tcp serve`` runs: MLflow's own scoring app (``/invocations``, ``/ping``, ``/health``,
    ``/version``, as ``mlflow models serve`` answers them) for the pyfunc model ``model_uri``, behind
    :class:`BodyLimit`.

    Raises
    ------
    InputError
        The model cannot be loaded (one line naming the URI and MLflow's reason).
    """
    import mlflow.pyfunc
    from mlflow.exceptions import MlflowException
    from mlflow.pyfunc import scoring_server

    try:
        model = mlflow.pyfunc.load_model(model_uri)
    except MlflowException as e:
        raise InputError(model_uri, f"cannot load the pyfunc model: {str(e).strip().splitlines()[0]}") from None
    return BodyLimit(scoring_server.init(model), max_body_bytes)


def serve(model_uri: str, host: str = "127.0.0.1", port: int = 5000, max_body_bytes: int = MAX_BODY_BYTES) -> None:
    """Serve the pyfunc model ``model_uri`` (``runs:/<id>/model``, ``models:/...``, a model folder) over HTTP with
    uvicorn until interrupted: :func:`scoring_app`."""
    import uvicorn

    uvicorn.run(scoring_app(model_uri, max_body_bytes), host=host, port=int(port), log_level="info")
