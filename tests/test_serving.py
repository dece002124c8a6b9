"""Serving (issue 7): the trained model logged as an MLflow pyfunc model (models from code) loads in-process
and is served by `mlflow models serve` over HTTP with the numbers `tcp predict` gives; bad requests get a
400 naming what was wrong."""

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from mlflow.exceptions import MlflowException
from mlflow.tracking._tracking_service.utils import _use_tracking_uri

from tcp.data.runlog import read_runlog
from tcp.core.errors import InputError, TcpError
from tcp.online.predict import Predictor, main
from tcp.online.serving import OUTPUT_COLUMNS, encode_image
from tcp.reporting.tracking.job import JobRun

pytestmark = pytest.mark.slow  # a model logged to an MLflow store and served (in process and over HTTP)

BIN = Path(sys.executable).parent
SERVER_START_TIMEOUT_S = 120
VALUES = ("mean", "std", "std_f", "q05", "q95")


@pytest.fixture(scope="module")
def logged(trained, tmp_path_factory):
    """The model logged by a JobRun as tcp.experiment logs it: model.npz and the pyfunc model ``model``."""
    d = tmp_path_factory.mktemp("serving")
    uri = f"sqlite:///{d}/mlflow.db"
    with _use_tracking_uri(uri):  # JobRun sets MLflow's global tracking URI; restored afterwards
        with JobRun({"tracking": {"uri": uri, "experiment": "serving"}}) as tr:
            tr.log_artifact(trained["model_path"])
            info = tr.log_pyfunc_model(trained["model_path"])
    run_id = tr.run_id
    images = [read_runlog(trained["run"]).image_path(i) for i in (0, 3, 5)]
    return {"uri": uri, "run_id": run_id, "info": info, "dir": d, "images": images, **trained}


def load_pyfunc(logged):
    """``mlflow.pyfunc.load_model("runs:/<id>/model")`` from the fixture's store."""
    import mlflow

    with _use_tracking_uri(logged["uri"]):
        return mlflow.pyfunc.load_model(f"runs:/{logged['run_id']}/model")


def expected_rows(model_path, images, frame_ids):
    p = Predictor.load(model_path)
    rows = []
    for i, (img, fid) in enumerate(zip(images, frame_ids)):
        for r in p.predict_file(img, frame_id=fid).rows():
            rows.append({"row": i, "frame_id": fid, **{k: r[k] for k in OUTPUT_COLUMNS[2:]}})
    return pd.DataFrame(rows, columns=list(OUTPUT_COLUMNS))


def assert_same_predictions(got: pd.DataFrame, want: pd.DataFrame, rtol=1e-12):
    assert list(got.columns) == list(OUTPUT_COLUMNS)
    assert len(got) == len(want)
    assert got["row"].tolist() == want["row"].tolist()
    assert got["frame_id"].tolist() == want["frame_id"].tolist()
    assert got["side"].tolist() == want["side"].tolist()
    assert got["non_uniform"].astype(bool).tolist() == want["non_uniform"].tolist()
    for k in VALUES:
        np.testing.assert_allclose(got[k].to_numpy(float), want[k].to_numpy(float), rtol=rtol, atol=0, err_msg=k)


# ---- in-process ------------------------------------------------------------------------------------


def test_pyfunc_model_loads_in_process_and_predicts_as_the_predictor(logged):
    model = load_pyfunc(logged)
    # models from code: MLflow's code-model loader and the model's signature
    meta = model.metadata
    assert meta.flavors["python_function"]["loader_module"] == "mlflow.pyfunc.loaders.code_model"
    assert meta.get_input_schema().input_names() == ["image", "frame_id", "speed"]
    assert meta.get_output_schema().input_names() == list(OUTPUT_COLUMNS)
    images = logged["images"]
    got = model.predict(pd.DataFrame({"image": [encode_image(p) for p in images], "frame_id": [0, 3, 5]}))
    assert_same_predictions(got, expected_rows(logged["model_path"], images, [0, 3, 5]))
    # frame_id is optional
    got = model.predict(pd.DataFrame({"image": [encode_image(images[1])]}))
    assert_same_predictions(got, expected_rows(logged["model_path"], images[1:2], [None]))
    assert got["frame_id"].tolist() == [None, None]


def test_tcp_predict_takes_the_pyfunc_model_as_its_model(logged):
    img = read_runlog(logged["run"]).load_image(2)
    want = Predictor.load(logged["model_path"])(img).mean
    got = Predictor.load(f"runs:/{logged['run_id']}/model", tracking_uri=logged["uri"])(img).mean
    np.testing.assert_array_equal(got, want)


def test_bad_input_in_process_is_an_mlflow_error_naming_the_problem(logged):
    model = load_pyfunc(logged)
    good = encode_image(logged["images"][0])
    ok, small = cv2.imencode(".png", np.zeros((48, 64, 3), np.uint8))
    cases = [
        (["not base64 !!"], r"request row 0: column 'image' is not valid base64"),
        ([good, encode_image(b"neither a JPEG nor a PNG")], r"request row 1: cannot decode image"),
        (
            [encode_image(small.tobytes())],
            r"request row 0: wrong image size: the image is 64 x 48 pixels but this model's "
            r"camera takes 1920 x 1080 images",
        ),
    ]
    for images, message in cases:
        with pytest.raises(MlflowException, match=message) as e:
            model.predict(pd.DataFrame({"image": images}))
        assert e.value.get_http_status_code() == 400
    # ROIs that leave the image (a robot whose wheel tracks lie 3 m to the sides)
    from tcp.robot.geometry import RobotGeometry

    model.unwrap_python_model().predictor.robot = RobotGeometry(track_inner_half=3.0)
    with pytest.raises(
        MlflowException, match=r"request row 0 \(frame_id 7\): roi_outside_image .*outside the 1920 x 1080"
    ):
        model.predict(pd.DataFrame({"image": [good], "frame_id": [7]}))


def test_tracking_disabled_logs_no_model(trained):
    with JobRun({"tracking": {"enabled": False}}) as tr:
        assert tr.log_pyfunc_model(trained["model_path"]) is None
    assert tr.run_id is None


# ---- over HTTP -------------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def http(method, url, body=None, timeout=60):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode()


def _die_with_parent():
    """In the server's CLI process: SIGTERM when pytest dies, even by SIGKILL (uvicorn, its child, follows it)."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def stop_server(proc):
    """SIGTERM the server's process group (mlflow CLI and uvicorn), SIGKILL what is left after 15 s."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            pass
        except ProcessLookupError:
            return
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # anything of the group still alive (uvicorn outliving the CLI)
    except ProcessLookupError:
        pass
    proc.wait(timeout=15)


def start_server(cmd, env, cwd, log_path):
    """Start a server command (``mlflow models serve``, ``tcp serve``) in its own process group, its output to
    ``log_path``; it dies with pytest (:func:`_die_with_parent`) and :func:`stop_server` stops it."""
    with open(log_path, "wb") as log:
        return subprocess.Popen(
            cmd,
            env=env,
            cwd=cwd,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )


def wait_ready(proc, base, log_path):
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(
                f"the server ({proc.args[0]} ...) exited with {proc.returncode}:\n{log_path.read_text()[-3000:]}"
            )
        try:
            if http("GET", f"{base}/ping", timeout=2)[0] == 200:
                return
        except (urllib.error.URLError, ConnectionError, OSError):
            pass
        time.sleep(0.5)
    pytest.fail(
        f"the server ({proc.args[0]} ...) not ready after {SERVER_START_TIMEOUT_S} s:\n{log_path.read_text()[-3000:]}"
    )


@pytest.mark.slow
def test_mlflow_models_serve_answers_as_tcp_predict(logged, tmp_path, capsys):
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    env = {
        **os.environ,
        "MLFLOW_TRACKING_URI": logged["uri"],
        "MLFLOW_DISABLE_TELEMETRY": "true",
        "DO_NOT_TRACK": "true",
        # `mlflow models serve` runs `uvicorn` from PATH: the one of this environment
        "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
    }
    log_path = tmp_path / "serve.log"
    cmd = [
        str(BIN / "mlflow"),
        "models",
        "serve",
        "-m",
        f"runs:/{logged['run_id']}/model",
        "--env-manager",
        "local",
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
    ]
    t0 = time.monotonic()
    proc = start_server(cmd, env, tmp_path, log_path)
    try:
        wait_ready(proc, base, log_path)
        started = time.monotonic() - t0
        image = logged["images"][1]
        status, body = http(
            "POST",
            f"{base}/invocations",
            {"dataframe_split": {"columns": ["image", "frame_id"], "data": [[encode_image(image), 3]]}},
        )
        assert status == 200, body
        got = pd.DataFrame(json.loads(body)["predictions"])
        # the same numbers as the Predictor (JSON floats round-trip exactly) ...
        assert_same_predictions(got, expected_rows(logged["model_path"], [image], [3]))
        # ... and as `tcp predict` on the same image (its CSV holds 9 significant digits)
        out = tmp_path / "p.csv"
        assert main(["--model", str(logged["model_path"]), str(image), "--out", str(out)]) == 0
        with open(out, newline="") as f:
            rows = list(csv.DictReader(f))
        assert [r["side"] for r in rows] == got["side"].tolist() == ["left", "right"]
        for k in VALUES:
            np.testing.assert_allclose(
                got[k].to_numpy(float), [float(r[k]) for r in rows], rtol=1e-8, atol=0, err_msg=k
            )
        assert [r["non_uniform"] == "True" for r in rows] == got["non_uniform"].tolist()

        # bad requests: 400 with a message naming what was wrong, no traceback
        ok, small = cv2.imencode(".png", np.zeros((48, 64, 3), np.uint8))
        bad = [
            ("@@@ not base64", "column 'image' is not valid base64"),
            (encode_image(b"\x89PNG truncated"), "cannot decode image"),
            (encode_image(small.tobytes()), "wrong image size: the image is 64 x 48 pixels"),
        ]
        for value, message in bad:
            status, body = http(
                "POST", f"{base}/invocations", {"dataframe_split": {"columns": ["image"], "data": [[value]]}}
            )
            assert status == 400, body
            doc = json.loads(body)
            assert doc["error_code"] == "INVALID_PARAMETER_VALUE"
            assert "request row 0" in doc["message"] and message in doc["message"], doc["message"]
            assert "Traceback" not in body and "stack_trace" not in doc
        total = time.monotonic() - t0
    finally:
        stop_server(proc)
    assert proc.poll() is not None
    log_text = log_path.read_text()
    # --env-manager local: the server ran in this environment, nothing was created or installed
    assert "virtualenv" not in log_text.lower() and "pip install" not in log_text, log_text[-3000:]
    with capsys.disabled():
        print(f"\n[serve] ready after {started:.1f} s, test body {total:.1f} s")


# ---- tcp serve: a request size bound (issue 27, item 7) --------------------------------------------

BODY_LIMIT = 8_000_000
"""The ``--max-body-bytes`` the test server runs with (one frame's request is well under it)."""
HUGE_BODY = 50 * 2**20
"""A 50 MiB request body: what ``mlflow models serve`` parses before tcp's model sees it."""


def peak_rss(pid) -> int:
    """The peak resident set size of process ``pid`` so far (bytes; ``VmHWM`` in ``/proc/<pid>/status``)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    raise AssertionError(f"no VmHWM in /proc/{pid}/status")


def raw_post(port, headers: dict, chunks, timeout=60) -> tuple[int, str]:
    """POST /invocations with ``headers``, sending ``chunks`` (bytes) on one thread while the answer is read on
    another, as a client that sends a huge body does; returns the answer's status and body. A server that
    answers before the body is read and closes the connection ends the sending (a broken pipe: expected)."""
    import threading

    sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    head = "".join(f"{k}: {v}\r\n" for k, v in {"Host": f"127.0.0.1:{port}", **headers}.items())
    sock.sendall(f"POST /invocations HTTP/1.1\r\n{head}\r\n".encode())

    def send_body():
        try:
            for chunk in chunks:
                sock.sendall(chunk)
        except OSError:  # the server answered and closed the connection
            pass

    sender = threading.Thread(target=send_body, daemon=True)
    sender.start()
    answer = b""
    try:
        while b"\r\n\r\n" not in answer or len(answer) < answer.index(b"\r\n\r\n") + 4 + _content_length(answer):
            data = sock.recv(65536)
            if not data:
                break
            answer += data
    finally:
        sock.close()
        sender.join(timeout=timeout)
    status = int(answer.split(b" ", 2)[1])
    return status, answer.split(b"\r\n\r\n", 1)[1].decode(errors="replace")


def _content_length(answer: bytes) -> int:
    for line in answer.split(b"\r\n\r\n", 1)[0].split(b"\r\n")[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            return int(value)
    return 0


@pytest.mark.slow
def test_tcp_serve_answers_as_mlflow_serve_and_refuses_a_huge_body_before_reading_it(logged, tmp_path, capsys):
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    env = {
        **os.environ,
        "MLFLOW_TRACKING_URI": logged["uri"],
        "MLFLOW_DISABLE_TELEMETRY": "true",
        "DO_NOT_TRACK": "true",
    }
    log_path = tmp_path / "serve.log"
    cmd = [
        sys.executable,
        "-c",
        "import sys; from tcp.cli import main; sys.exit(main())",
        "serve",
        "--model",
        f"runs:/{logged['run_id']}/model",
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--max-body-bytes",
        str(BODY_LIMIT),
    ]
    proc = start_server(cmd, env, tmp_path, log_path)
    try:
        wait_ready(proc, base, log_path)
        # a normal request: the answer `mlflow models serve` gives (the same numbers as the Predictor) ...
        image = logged["images"][1]
        status, body = http(
            "POST",
            f"{base}/invocations",
            {"dataframe_split": {"columns": ["image", "frame_id"], "data": [[encode_image(image), 3]]}},
        )
        assert status == 200, body
        assert_same_predictions(
            pd.DataFrame(json.loads(body)["predictions"]), expected_rows(logged["model_path"], [image], [3])
        )
        # ... and its 400 for a bad row
        status, body = http(
            "POST", f"{base}/invocations", {"dataframe_split": {"columns": ["image"], "data": [["@@@"]]}}
        )
        assert status == 400 and "request row 0: column 'image' is not valid base64" in json.loads(body)["message"], (
            body
        )
        baseline = peak_rss(proc.pid)

        # a 50 MiB body announced by its Content-Length: 413 before a byte of it is read
        chunk = b"x" * 2**20
        status, body = raw_post(
            port,
            {"Content-Type": "application/json", "Content-Length": str(HUGE_BODY)},
            (chunk for _ in range(HUGE_BODY // len(chunk))),
        )
        assert status == 413, body
        assert f"{HUGE_BODY} bytes" in body and f"at most {BODY_LIMIT}" in body, body
        after_length = peak_rss(proc.pid)

        # the same body chunked (no Content-Length): 413 once the bytes read pass the limit
        chunked = (f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n" for _ in range(HUGE_BODY // len(chunk)))
        status, body = raw_post(
            port, {"Content-Type": "application/json", "Transfer-Encoding": "chunked"}, (*chunked, b"0\r\n\r\n")
        )
        assert status == 413, body
        assert f"more than {BODY_LIMIT} bytes" in body, body
        after_chunked = peak_rss(proc.pid)

        # still serving
        assert http("GET", f"{base}/ping")[0] == 200
    finally:
        stop_server(proc)
    with capsys.disabled():
        print(
            f"\n[tcp serve] peak RSS {baseline / 2**20:.0f} MiB after a normal request, +{(after_length - baseline) / 2**20:.1f} "
            f"MiB after a {HUGE_BODY // 2**20} MiB body (Content-Length), +{(after_chunked - baseline) / 2**20:.1f} MiB "
            "after it chunked"
        )
    assert after_length - baseline < 4 * 2**20, "the announced body was read"
    assert after_chunked - baseline < 2 * BODY_LIMIT, "the chunked body was kept past the limit"


# ---- image size before decoding (issue 12, defect 9) -----------------------------------------------


def png_header(width, height, idat=b"") -> bytes:
    """The first bytes of a PNG file claiming ``width`` x ``height`` RGB pixels (8 bit), with an IDAT chunk."""
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def test_a_huge_image_is_refused_from_its_header_before_decoding(monkeypatch):
    import types
    import zlib

    from tcp.online import serving

    calls = []

    def no_decode(*args, **kwargs):  # a 20000 x 20000 RGB image would take 1.2 GB
        calls.append(args)
        raise AssertionError("the image was decoded")

    monkeypatch.setattr(cv2, "imdecode", no_decode)
    from tcp.model.speed import check_speed

    predictor = types.SimpleNamespace(
        calibration=types.SimpleNamespace(width=1920, height=1080),  # a speed-blind model
        check_speed=lambda speed, option, where: check_speed(None, speed, where, option),
    )
    data = png_header(20000, 20000, zlib.compress(b"\x00" * 60001))  # one row of the 20000 claimed
    with pytest.raises(
        InputError,
        match=r"request row 0: wrong image size: the image is 20000 x 20000 pixels but this "
        r"model's camera takes 1920 x 1080 images",
    ):
        serving.predict_table(predictor, pd.DataFrame({"image": [encode_image(data)]}))
    assert calls == []


def jpeg_header(width, height, marker=0xC0) -> bytes:
    """SOI, an APP1 segment, then a start-of-frame segment declaring ``width`` x ``height`` (3 components)."""
    import struct

    app1 = b"Exif\x00\x00" + bytes(40)
    sof = struct.pack(">BHHB", 8, height, width, 3) + bytes([1, 0x22, 0, 2, 0x11, 1, 3, 0x11, 1])
    return (
        b"\xff\xd8"
        + b"\xff\xe1"
        + struct.pack(">H", len(app1) + 2)
        + app1
        + bytes([0xFF, marker])
        + struct.pack(">H", len(sof) + 2)
        + sof
    )


@pytest.mark.parametrize(
    "ext, params",
    [(".png", []), (".jpg", []), (".jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])],
    ids=["png", "jpeg", "progressive-jpeg"],
)
def test_image_size_reads_the_header_as_opencv_decodes_it(ext, params):
    from tcp.online.serving import image_size

    rng = np.random.default_rng(3)
    for h, w in ((23, 37), (1080, 1920), (1, 5)):
        ok, buf = cv2.imencode(ext, rng.integers(0, 255, (h, w, 3), dtype=np.uint8), params)
        data = buf.tobytes()
        assert image_size(data) == (w, h) == cv2.imdecode(buf, cv2.IMREAD_COLOR).shape[1::-1]


def test_image_size_of_crafted_and_broken_headers():
    from tcp.online.serving import image_size

    assert image_size(png_header(20000, 20000)) == (20000, 20000)
    assert image_size(jpeg_header(20000, 15000)) == (20000, 15000)
    assert image_size(jpeg_header(640, 480, marker=0xC2)) == (640, 480)  # progressive
    assert image_size(b"\xff\xd8\xff\xc4\x00\x04\x00\x00" + jpeg_header(64, 48)[2:]) == (64, 48)  # DHT is not a frame
    for broken in (
        b"",
        b"\x89PNG",
        png_header(5, 5)[:20],
        b"\xff\xd8",
        jpeg_header(640, 480)[:-12],
        b"\xff\xd8\xff\xda\x00\x04\x00\x00",
        b"\xff\xd8\x00\x00\x00\x00",
        b"GIF89a" + bytes(20),
        b"BM" + bytes(60),
    ):
        assert image_size(broken) is None, broken


def test_decode_image_refuses_a_huge_jpeg_and_too_many_pixels_before_decoding(monkeypatch):
    from tcp.online import serving

    monkeypatch.setattr(cv2, "imdecode", lambda *a, **k: pytest.fail("the image was decoded"))
    with pytest.raises(
        InputError,
        match=r"row 2: wrong image size: the image is 20000 x 20000 pixels but this model's "
        r"camera takes 1920 x 1080",
    ):
        serving.decode_image(jpeg_header(20000, 20000), "row 2", expected_size=(1920, 1080))
    with pytest.raises(InputError, match=r"x: wrong image size: the image is 20000 x 20000 pixels; at most 40000000"):
        serving.decode_image(encode_image(png_header(20000, 20000)), "x")
    with pytest.raises(InputError, match="cannot decode image"):
        serving.decode_image(encode_image(b"BM" + bytes(60)), "x")  # a BMP: not what a request may hold


# ---- what a served model trusts (issue 12) ---------------------------------------------------------


def downloaded_model(logged, dst):
    """A local copy of the logged pyfunc model folder ``runs:/<id>/model``."""
    import shutil

    import mlflow

    with _use_tracking_uri(logged["uri"]):
        src = mlflow.artifacts.download_artifacts(
            artifact_uri=f"runs:/{logged['run_id']}/model", tracking_uri=logged["uri"]
        )
    return Path(shutil.copytree(src, dst))


def test_the_logged_model_records_its_hashes_and_loads_from_a_copy(logged, tmp_path):
    import hashlib

    import mlflow
    from mlflow.models import Model

    from tcp.online import serving

    folder = downloaded_model(logged, tmp_path / "model")
    config = Model.load(str(folder)).flavors["python_function"]["config"]
    assert config["code_sha256"] == hashlib.sha256(serving.MODEL_CODE.encode()).hexdigest()
    assert config["model_sha256"] == hashlib.sha256(Path(logged["model_path"]).read_bytes()).hexdigest()
    assert (folder / serving.CODE_FILE).read_text() == serving.MODEL_CODE
    model = mlflow.pyfunc.load_model(str(folder))
    assert model.unwrap_python_model().predictor is not None


def test_a_served_model_with_an_edited_code_file_or_a_swapped_model_npz_is_refused(logged, tmp_path):
    import shutil

    import mlflow

    from tcp.online import serving

    edited = downloaded_model(logged, tmp_path / "edited")
    with open(edited / serving.CODE_FILE, "a") as f:
        f.write("# edited after logging\n")
    with pytest.raises(
        InputError,
        match=rf"{serving.CODE_FILE}: the model's code file has SHA-256 [0-9a-f]{{64}}, not "
        rf"{serving.code_sha256()}",
    ):
        mlflow.pyfunc.load_model(str(edited))
    swapped = downloaded_model(logged, tmp_path / "swapped")
    npz = next(swapped.rglob("model.npz"))
    shutil.copy(Path(__file__).parent / "fixtures" / "models" / "tcp.gated_model-1-predictor.npz", npz)
    with pytest.raises(
        InputError,
        match=r"model.npz: SHA-256 [0-9a-f]{64} differs from [0-9a-f]{64}, recorded when the "
        r"model was logged",
    ):
        mlflow.pyfunc.load_model(str(swapped))


def test_a_crafted_model_from_the_tracking_server_runs_nothing(logged, tmp_path):
    """``runs:/<id>/model.npz`` from a (shared) MLflow store is an untrusted file like any other."""
    from mlflow import MlflowClient
    from test_model_trust import FIXTURE, _written, rewrite_model, writer

    marker = tmp_path / "payload-ran"
    crafted = rewrite_model(
        FIXTURE,
        tmp_path / "model.npz",
        lambda doc: doc["meta"]["stages"]["descriptor"].update(thresholds=writer(marker)),
    )
    client = MlflowClient(logged["uri"])
    run = client.create_run(client.get_experiment_by_name("serving").experiment_id)
    client.log_artifact(run.info.run_id, str(crafted))
    client.set_terminated(run.info.run_id)
    with pytest.raises(TcpError) as e:
        Predictor.load(f"runs:/{run.info.run_id}/model.npz", tracking_uri=logged["uri"])
    assert not _written(marker)
    assert "meta.stages.descriptor.thresholds: the _target_ 'numpy.save' is refused" in str(e.value)
