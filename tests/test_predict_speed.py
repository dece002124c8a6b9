"""Predicting at a planned speed (issue 17, item 5): a model trained with features.speed=true answers the same
number through `tcp predict --speed`, `Predictor(image, speed=)` and the served model's request; a speed outside
its training speeds is predicted and flagged; a speed-aware model asked without a speed, and a speed-blind one
given a speed, are errors naming the option."""

import csv
import json

import numpy as np
import pandas as pd
import pytest
import yaml
from mlflow.exceptions import MlflowException
from mlflow.tracking._tracking_service.utils import _use_tracking_uri

from tcp.data.runlog import read_runlog
from tcp.core.errors import InputError
from tcp.gp.predictive import SPEED_SD_MIN
from tcp.model.speed import META_KEY, SPEED_FEATURE, SpeedInput
from tcp.online import costmap
from tcp.online.predict import Predictor, main
from tcp.online.serving import OUTPUT_COLUMNS, encode_image
from tcp.reporting.tracking.job import JobRun
from tests.helpers import rewrite_model

pytestmark = pytest.mark.slow  # a model fitted on a simulated run, logged to an MLflow store

VALUES = ("mean", "std", "std_f", "q05", "q95")


@pytest.fixture(scope="module")
def speed_trained(trained, tmp_path_factory):
    """The `trained` fixture's samples with their window speed as the last column (as tcp.experiment appends
    it with features.speed=true), a model fitted and saved on them with the experiment's speed record, and the
    same model logged as a pyfunc model. The run is simulated at one speed: a narrow training speed range,
    whose spread is odometry noise (an sd below ``tcp.gp.predictive.SPEED_SD_MIN``), so the GP takes it as one
    speed. Its answer depends on the speed past that range, by the prior mean's slope
    (``tcp.gp.kernels.SpeedTrendMean``): the tests compare a speed inside the range with one above it, so a
    speed dropped anywhere between the request and the regressor would show."""
    from hydra import compose, initialize_config_dir

    from tcp.cli import conf_dir
    from tcp.experiment import build_stages, regressor_node, with_speed
    from tcp.model.gated import GatedModel

    d = tmp_path_factory.mktemp("speed")
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_small", "features.speed=true"])
    samples = with_speed(trained["samples"])
    assert samples.speed.std() < SPEED_SD_MIN
    model = GatedModel(build_stages(cfg)["regressor"], min_class_samples=4, gated=True).fit(
        samples.X, samples.y, trained["label"]
    )
    record = SpeedInput.from_speeds(samples.speed)
    meta = {
        **trained["meta"],
        "feature_names": list(samples.feature_names),
        "regressor": regressor_node(cfg),
        META_KEY: record.to_meta(),
    }
    path = model.save(d / "model.npz", meta=meta)
    uri = f"sqlite:///{d}/mlflow.db"
    with _use_tracking_uri(uri):
        with JobRun({"tracking": {"uri": uri, "experiment": "speed"}}) as tr:
            tr.log_artifact(path)
            tr.log_pyfunc_model(path)
    run = read_runlog(trained["run"])
    return {
        "dir": d,
        "samples": samples,
        "model": model,
        "model_path": path,
        "record": record,
        "uri": uri,
        "run_id": tr.run_id,
        "run": trained["run"],
        "images": [run.image_path(i) for i in (0, 3, 5)],
        "label": trained["label"],
    }


def pyfunc(bundle):
    import mlflow

    with _use_tracking_uri(bundle["uri"]):
        return mlflow.pyfunc.load_model(f"runs:/{bundle['run_id']}/model")


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def inside(record):
    return 0.5 * (record.low + record.high)


# ---- one number through every door -----------------------------------------------------------------


def test_training_frames_at_their_own_speed_get_the_models_prediction_on_their_features(speed_trained):
    s, p = speed_trained["samples"], Predictor.load(speed_trained["model_path"])
    assert p.speed_input == speed_trained["record"] and s.feature_names[-1] == SPEED_FEATURE
    run = read_runlog(speed_trained["run"])
    want = speed_trained["model"].predict(s.X, speed_trained["label"])
    index = {int(f): i for i, f in enumerate(run.frame_id)}
    for f in np.unique(s.frame_id):
        rows = np.flatnonzero(s.frame_id == f)
        assert np.ptp(s.speed[rows]) == 0  # both ROIs of a frame share its window speed
        got = p(run.load_image(index[int(f)]), speed=float(s.speed[rows[0]]))
        np.testing.assert_allclose(got.mean[s.side[rows]], want.mean[rows], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(got.std[s.side[rows]], want.std_y[rows], rtol=1e-9, atol=1e-12)
        assert got.speed_extrapolation is False


def test_tcp_predict_the_predictor_and_the_served_model_answer_the_same_at_a_speed(speed_trained, tmp_path):
    rec, images = speed_trained["record"], speed_trained["images"]
    p = Predictor.load(speed_trained["model_path"])
    served = pyfunc(speed_trained)
    assert served.metadata.get_input_schema().input_names() == ["image", "frame_id", "speed"]
    for speed in (inside(rec), 2.0 * rec.high):
        want = [p.predict_file(img, speed=speed) for img in images]
        # the model on the frame's features with this speed appended: the speed reaches the regressor
        got = served.predict(
            pd.DataFrame({"image": [encode_image(i) for i in images], "frame_id": [0, 3, 5], "speed": [speed] * 3})
        )
        assert list(got.columns) == list(OUTPUT_COLUMNS) and len(got) == 6
        for k in VALUES:
            np.testing.assert_allclose(
                got[k].to_numpy(float), np.concatenate([getattr(w, k) for w in want]), rtol=1e-12, atol=0, err_msg=k
            )
        assert got["speed"].tolist() == [speed] * 6
        assert got["speed_extrapolation"].tolist() == [speed > rec.high] * 6
        out = tmp_path / f"p{speed:g}.csv"
        args = ["--model", str(speed_trained["model_path"]), str(images[1]), "--speed", repr(speed), "--out", str(out)]
        assert main(args) == 0
        rows = read_rows(out)
        assert [r["side"] for r in rows] == ["left", "right"]
        for k in VALUES:  # the CSV holds 9 significant digits
            np.testing.assert_allclose([float(r[k]) for r in rows], getattr(want[1], k), rtol=1e-8, atol=0, err_msg=k)
        assert all(float(r["speed"]) == pytest.approx(speed, rel=1e-8) for r in rows)
        assert {r["speed_extrapolation"] for r in rows} == {str(speed > rec.high)}
    # and the speed changes the answer: otherwise the comparison above could not tell a speed that was dropped
    a, b = (p.predict_file(images[0], speed=v).mean for v in (inside(rec), 2.0 * rec.high))
    assert np.all(np.abs(a - b) > 1e-6), (a, b)


def test_a_narrow_training_speed_range_flags_extrapolation_outside_it_and_not_inside(speed_trained, tmp_path):
    rec, image = speed_trained["record"], speed_trained["images"][0]
    assert rec.high - rec.low < 0.05 * rec.high  # one simulated speed: a narrow range
    p = Predictor.load(speed_trained["model_path"])
    flags = {v: p.predict_file(image, speed=v).speed_extrapolation for v in (rec.low, inside(rec), rec.high)}
    assert flags == {rec.low: False, inside(rec): False, rec.high: False}
    for v in (1.25 * rec.high, 0.4, 0.5 * rec.low):
        assert p.predict_file(image, speed=v).speed_extrapolation is True, v
    # the JSON output and the served response carry the flag too
    out = tmp_path / "p.json"
    assert main(["--model", str(speed_trained["model_path"]), str(image), "--speed", "0.4", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["frames"][0]["speed"] == 0.4 and doc["frames"][0]["speed_extrapolation"] is True
    got = pyfunc(speed_trained).predict(pd.DataFrame({"image": [encode_image(image)] * 2, "speed": [inside(rec), 0.4]}))
    assert got["speed_extrapolation"].tolist() == [False, False, True, True]


def test_a_speed_aware_model_without_a_speed_is_an_error_naming_the_option(speed_trained, capsys):
    image = speed_trained["images"][0]
    p = Predictor.load(speed_trained["model_path"])
    with pytest.raises(
        InputError,
        match=r"this model takes the planned speed as an input .*give it with speed= "
        r"\(m/s\)",
    ):
        p.predict_file(image)
    with pytest.raises(InputError, match=r"give it with speed="):
        p.predict_path(speed_trained["run"])
    assert main(["--model", str(speed_trained["model_path"]), str(image)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("tcp predict: error: ") and "give it with --speed (m/s)" in err and "Traceback" not in err
    served = pyfunc(speed_trained)
    for frame in (
        pd.DataFrame({"image": [encode_image(image)]}),  # no speed column
        pd.DataFrame({"image": [encode_image(image)] * 2, "speed": [0.2, None]}),
    ):  # row 1 has none
        with pytest.raises(
            MlflowException,
            match=r"request row \d: this model takes the planned speed .*give it with "
            r"column 'speed' \(m/s\)",
        ) as e:
            served.predict(frame)
        assert e.value.get_http_status_code() == 400
    for bad in ("0", "-0.3", "nan", "inf"):
        assert main(["--model", str(speed_trained["model_path"]), str(image), "--speed", bad]) == 1
        assert "--speed must be a finite speed > 0 in m/s" in capsys.readouterr().err


def test_a_speed_blind_model_refuses_a_speed(trained, capsys, tmp_path):
    image = read_runlog(trained["run"]).image_path(0)
    p = Predictor.load(trained["model_path"])
    assert p.speed_input is None
    with pytest.raises(InputError, match=r"speed= was given \(0\.4\) but this model was trained without speed"):
        p.predict_file(image, speed=0.4)
    assert main(["--model", str(trained["model_path"]), str(image), "--speed", "0.4"]) == 1
    assert "--speed was given (0.4) but this model was trained without speed" in capsys.readouterr().err
    # without a speed it predicts as before, its speed columns empty
    out = tmp_path / "p.csv"
    assert main(["--model", str(trained["model_path"]), str(image), "--out", str(out)]) == 0
    assert {(r["speed"], r["speed_extrapolation"]) for r in read_rows(out)} == {("", "")}
    frame = p.predict_file(image)
    assert frame.speed is None and frame.speed_extrapolation is None


def test_the_served_speed_blind_model_refuses_a_speed_column(trained):
    from tcp.online.serving import TcpCostModel, predict_table

    image = encode_image(read_runlog(trained["run"]).image_path(0))
    p = Predictor.load(trained["model_path"])
    with pytest.raises(
        InputError,
        match=r"^request row 1: column 'speed' was given \(0\.3\) but this model was "
        r"trained without speed",
    ):
        predict_table(p, pd.DataFrame({"image": [image, image], "speed": [None, 0.3]}))
    with pytest.raises(MlflowException, match=r"request row 0: column 'speed' was given"):
        TcpCostModel(p).predict(None, pd.DataFrame({"image": [image], "speed": [0.3]}))
    got = predict_table(p, pd.DataFrame({"image": [image], "speed": [None]}))  # an empty speed cell is no speed
    assert got["speed"].tolist() == [None, None] and got["speed_extrapolation"].tolist() == [None, None]


def test_a_costmap_at_a_planned_speed_holds_the_predictions_at_that_speed(speed_trained, tmp_path):
    rec, model = speed_trained["record"], str(speed_trained["model_path"])
    maps = {}
    for name, speed in (("in", inside(rec)), ("fast", 2.0 * rec.high)):
        cm = tmp_path / name
        assert (
            main(
                [
                    "--model",
                    model,
                    str(speed_trained["run"]),
                    "--speed",
                    repr(speed),
                    "--out",
                    str(tmp_path / f"{name}.csv"),
                    "--costmap",
                    str(cm),
                    "--no-progress",
                ]
            )
            == 0
        )
        doc = yaml.safe_load((cm / "costmap.yaml").read_text())
        assert doc["planned_speed"] == speed and doc["speed_unit"] == "m/s"
        assert doc["speed_extrapolation"] is (speed > rec.high)
        points = read_rows(cm / "costmap_points.csv")
        preds = {(r["frame_id"], r["side"]): float(r["mean"]) for r in read_rows(tmp_path / f"{name}.csv")}
        np.testing.assert_allclose(
            [float(q["mean"]) for q in points], [preds[(q["frame_id"], q["side"])] for q in points], rtol=1e-8
        )
        maps[name] = np.array([float(q["mean"]) for q in points])
    assert np.all(np.abs(maps["in"] - maps["fast"]) > 1e-6)


def test_a_costmap_is_at_one_speed(speed_trained):
    p = Predictor.load(speed_trained["model_path"])
    result = p.predict_path(speed_trained["run"], speed=inside(speed_trained["record"]))
    result.frames[1].speed = 0.9
    with pytest.raises(
        InputError,
        match=r"predicted at different speeds .*a costmap holds the cost at one planned "
        r"speed",
    ):
        costmap.write_run_costmap("unused", result, (0.4, 0.7), result.run.robot)


def test_a_model_file_whose_speed_record_does_not_match_its_regressor_is_refused(speed_trained, trained, tmp_path):
    without = rewrite_model(speed_trained["model_path"], tmp_path / "a.npz", lambda doc: doc["meta"].pop(META_KEY))
    with pytest.raises(
        InputError,
        match=r"the regressor takes 17 features but the saved descriptor gives 16; the "
        r"model file is inconsistent",
    ):
        Predictor.load(without)
    record = speed_trained["record"].to_meta()
    added = rewrite_model(
        trained["model_path"], tmp_path / "b.npz", lambda doc: doc["meta"].__setitem__(META_KEY, record)
    )
    with pytest.raises(InputError, match=r"takes 16 features but the saved descriptor gives 17 with the speed"):
        Predictor.load(added)


def test_mlflow_models_serve_answers_at_the_requested_speed_as_the_predictor(speed_trained, tmp_path):
    import os

    from tests.test_serving import BIN, free_port, http, start_server, stop_server, wait_ready

    rec, image = speed_trained["record"], speed_trained["images"][1]
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    env = {
        **os.environ,
        "MLFLOW_TRACKING_URI": speed_trained["uri"],
        "MLFLOW_DISABLE_TELEMETRY": "true",
        "DO_NOT_TRACK": "true",
        "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
    }
    log_path = tmp_path / "serve.log"
    cmd = [
        str(BIN / "mlflow"),
        "models",
        "serve",
        "-m",
        f"runs:/{speed_trained['run_id']}/model",
        "--env-manager",
        "local",
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
    ]
    proc = start_server(cmd, env, tmp_path, log_path)
    try:
        wait_ready(proc, base, log_path)
        p = Predictor.load(speed_trained["model_path"])
        speeds = [inside(rec), 0.4]
        status, body = http(
            "POST",
            f"{base}/invocations",
            {
                "dataframe_split": {
                    "columns": ["image", "frame_id", "speed"],
                    "data": [[encode_image(image), 3, v] for v in speeds],
                }
            },
        )
        assert status == 200, body
        got = pd.DataFrame(json.loads(body)["predictions"])
        for k in VALUES:  # JSON floats round-trip exactly
            want = np.concatenate([getattr(p.predict_file(image, speed=v), k) for v in speeds])
            np.testing.assert_allclose(got[k].to_numpy(float), want, rtol=1e-12, atol=0, err_msg=k)
        assert got["speed"].tolist() == [speeds[0]] * 2 + [0.4] * 2
        assert got["speed_extrapolation"].tolist() == [False, False, True, True]
        status, body = http(
            "POST", f"{base}/invocations", {"dataframe_split": {"columns": ["image"], "data": [[encode_image(image)]]}}
        )
        assert status == 400, body
        doc = json.loads(body)
        assert "request row 0: this model takes the planned speed" in doc["message"]
        assert "give it with column 'speed' (m/s)" in doc["message"] and "Traceback" not in body
    finally:
        stop_server(proc)
