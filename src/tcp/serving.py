"""Serving a trained model over HTTP: an MLflow pyfunc model around :class:`tcp.predict.Predictor` (issue 7).

A training run logs its ``model.npz`` as an MLflow *models-from-code* pyfunc model named ``model``
(:func:`log_pyfunc_model`; ``JobRun.log_pyfunc_model`` in :mod:`tcp.tracking`), so that::

    MLFLOW_TRACKING_URI=sqlite:///outputs/mlflow.db \\
        mlflow models serve -m runs:/<run id>/model --env-manager local --host 127.0.0.1 --port 5001

answers prediction requests, and ``mlflow.pyfunc.load_model("runs:/<run id>/model")`` gives the same model
in-process. The model's code is the three-line file :data:`MODEL_CODE` (it imports :class:`TcpCostModel`
from the installed tcp and calls ``mlflow.models.set_model``); the fitted model is the artifact ``model``
(``model.npz``), loaded by :meth:`TcpCostModel.load_context` with :meth:`tcp.predict.Predictor.load` -- the
same stages and the same per-frame code path as ``tcp predict``, so the numbers are the same.

Request (``POST /invocations``, ``Content-Type: application/json``)::

    {"dataframe_split": {"columns": ["image", "frame_id"], "data": [["<base64 JPEG/PNG>", 17], ...]}}

one row per frame: ``image`` the base64-encoded bytes of a JPEG or PNG file taken by the model's camera
(its calibration's size; a ``data:image/...;base64,`` prefix is accepted), ``frame_id`` optional. The
answer (``{"predictions": [...]}``) has one record per ROI, left then right for each frame, with the fields
``tcp predict`` writes: :data:`OUTPUT_COLUMNS` (``row`` is the request row; ``frame_id`` the one sent, or
null). A request with a row that is not base64, not a decodable image, of the wrong size or whose ROIs
leave the image is answered 400 with a message naming the row and what was wrong (no traceback); no row of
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

import mlflow.pyfunc
import numpy as np
import pandas as pd

import tcp
from tcp.errors import FrameError, InputError, TcpError

MODEL_NAME = "model"
"""Name of the logged model: ``runs:/<run id>/model``."""
ARTIFACT = "model"
"""Key of ``model.npz`` in the pyfunc model's artifacts (``context.artifacts``)."""
IMAGE_COLUMN = "image"
FRAME_ID_COLUMN = "frame_id"
OUTPUT_COLUMNS = ("row", "frame_id", "side", "non_uniform", "mean", "std", "std_f", "q05", "q95")
CODE_FILE = "tcp_cost_model.py"
MODEL_CODE = '''\
"""MLflow models-from-code entry point of a tcp traversability-cost model (written by tcp.serving)."""
import mlflow

from tcp.serving import TcpCostModel

mlflow.models.set_model(TcpCostModel())
'''


# ---- the pyfunc model ------------------------------------------------------------------------------


class TcpCostModel(mlflow.pyfunc.PythonModel):
    """Pyfunc model: a DataFrame of base64 images (column ``image``, optional ``frame_id``) in, one row per ROI out.

    ``load_context`` loads :class:`tcp.predict.Predictor` from the artifact ``model`` (``model.npz``).
    ``predict`` raises ``MlflowException`` (INVALID_PARAMETER_VALUE, HTTP 400 when served) for a bad row.
    """

    def __init__(self, predictor=None):
        self.predictor = predictor
        self._lock = threading.Lock()  # the server predicts on worker threads; a Predictor is not thread-safe

    def load_context(self, context):
        self.predictor = load_predictor(context.artifacts[ARTIFACT])

    def predict(self, context, model_input: pd.DataFrame, params: dict | None = None) -> pd.DataFrame:
        from mlflow.exceptions import MlflowException

        if self.predictor is None:
            raise MlflowException("the tcp model has no predictor: load it with mlflow.pyfunc.load_model")
        try:
            with self._lock:
                return predict_table(self.predictor, model_input)
        except TcpError as e:
            raise MlflowException.invalid_parameter_value(str(e)) from None


def load_predictor(model_npz):
    """The :class:`tcp.predict.Predictor` of a model file (the pyfunc's ``load_context``)."""
    from tcp.predict import Predictor

    return Predictor.load(model_npz)


def decode_image(value, where="image") -> np.ndarray:
    """RGB uint8 image from base64 text (or raw bytes) of a JPEG/PNG file; InputError naming ``where`` otherwise."""
    import cv2

    if isinstance(value, (bytes, bytearray, memoryview)):
        data = bytes(value)
    elif isinstance(value, str):
        text = value.strip()
        if text.startswith("data:") and "," in text:  # data:image/jpeg;base64,....
            text = text.split(",", 1)[1]
        try:
            data = base64.b64decode(text, validate=True)
        except (binascii.Error, ValueError) as e:
            raise InputError(where, f"column {IMAGE_COLUMN!r} is not valid base64 ({e}); expected the base64-encoded "
                                    "bytes of a JPEG or PNG file") from None
    else:
        missing = value is None or (isinstance(value, float) and np.isnan(value))
        got = "nothing" if missing else f"a {type(value).__name__}"
        raise InputError(where, f"column {IMAGE_COLUMN!r} holds {got}; expected the base64-encoded bytes of a JPEG or PNG file")
    buf = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if img is None:
        raise InputError(where, f"cannot decode image: column {IMAGE_COLUMN!r} decodes from base64 to {len(data)} bytes "
                                "that are not a JPEG or PNG file")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)  # as tcp.data.runlog.read_image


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


def predict_table(predictor, model_input) -> pd.DataFrame:
    """One row per ROI (:data:`OUTPUT_COLUMNS`) for each image row of ``model_input``.

    ``model_input``: a DataFrame (or a mapping of columns, or a list of records) with column ``image`` and
    optionally ``frame_id``. Raises InputError (or FrameError) naming the first bad row.
    """
    if isinstance(model_input, dict):
        model_input = pd.DataFrame(model_input)
    elif isinstance(model_input, list):
        model_input = pd.DataFrame.from_records(model_input)
    if not isinstance(model_input, pd.DataFrame):
        raise InputError("request", f"expected a table with column {IMAGE_COLUMN!r}, got {type(model_input).__name__}")
    if IMAGE_COLUMN not in model_input.columns:
        raise InputError("request", f"no column {IMAGE_COLUMN!r} (base64-encoded JPEG/PNG bytes); got columns "
                                    f"{[str(c) for c in model_input.columns]}")
    if len(model_input) == 0:
        raise InputError("request", "no rows; expected one row per image")
    has_id = FRAME_ID_COLUMN in model_input.columns
    rows = []
    for i, rec in enumerate(model_input.to_dict(orient="records")):
        where = f"request row {i}"
        fid = _frame_id(rec.get(FRAME_ID_COLUMN), where) if has_id else None
        if fid is not None:
            where += f" (frame_id {fid})"
        image = decode_image(rec.get(IMAGE_COLUMN), where)
        cal = predictor.calibration
        if image.shape[:2] != (cal.height, cal.width):
            raise InputError(where, f"wrong image size: the image is {image.shape[1]} x {image.shape[0]} pixels but this "
                                    f"model's camera takes {cal.width} x {cal.height} images")
        try:
            frame = predictor(image, frame_id=fid, source=where)
        except FrameError as e:  # "frame <where>: roi_outside_image (...)"
            raise InputError(where, str(e).split(": ", 1)[-1]) from None
        for r in frame.rows():
            rows.append({"row": i, "frame_id": fid, **{k: r[k] for k in OUTPUT_COLUMNS[2:]}})
    out = pd.DataFrame(rows, columns=list(OUTPUT_COLUMNS))
    out["frame_id"] = out["frame_id"].astype(object).where(out["frame_id"].notna(), None)
    return out


# ---- logging ---------------------------------------------------------------------------------------


def signature():
    """Input: ``image`` (string, base64), optional ``frame_id`` (long). Output: :data:`OUTPUT_COLUMNS`."""
    from mlflow.models import ModelSignature
    from mlflow.types import ColSpec, Schema

    inputs = Schema([ColSpec("string", IMAGE_COLUMN), ColSpec("long", FRAME_ID_COLUMN, required=False)])
    types = {"row": "long", "frame_id": "long", "side": "string", "non_uniform": "boolean"}
    outputs = Schema([ColSpec(types.get(c, "double"), c, required=c != "frame_id") for c in OUTPUT_COLUMNS])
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

    from tcp.predict import read_model_document

    path = Path(model_npz).resolve()
    if not path.is_file():
        raise InputError(path, "no such model file")
    read_model_document(path)
    if run_id is None:
        active = mlflow.active_run()
        if active is None:
            raise RuntimeError("log_pyfunc_model: no active MLflow run; start one or pass run_id")
        run_id = active.info.run_id
    with tempfile.TemporaryDirectory(prefix="tcp-pyfunc-") as tmp, _no_uv_project(), warnings.catch_warnings():
        # a frame is ~1 MB of base64: no input example is stored, the signature says what the model takes
        warnings.filterwarnings("ignore", message=".*input example was not provided.*")
        code = Path(tmp) / CODE_FILE
        code.write_text(MODEL_CODE)
        # mlflow.pyfunc.log_model without its run_id limitation: the same call it makes
        return Model.log(artifact_path=None, name=name, flavor=mlflow.pyfunc, run_id=run_id, python_model=str(code),
                         artifacts={ARTIFACT: str(path)}, signature=signature(),
                         pip_requirements=pip_requirements(), flavor_name="pyfunc.ModelFromCode")
