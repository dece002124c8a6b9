"""End to end: `tcp train` on the small simulated data, a CD-gate multirun, and a failing child.

The `tcp train` and `tcp predict` commands run through `tcp.cli.main` in one Python process kept for the
test run (the tcp_session fixture, tests/tcp_session.py), which pays for the imports once instead of once per
command; the failing sweep runs as the console script, since its parent run is closed when its process exits."""

import subprocess

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

pytestmark = pytest.mark.slow


def tcp(tcp_exe, tmp_path, *args, check=True):
    r = subprocess.run([tcp_exe, *args], cwd=tmp_path, capture_output=True, text=True, timeout=900)
    if check and r.returncode != 0:
        raise AssertionError(f"tcp {' '.join(args)} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-5000:]}")
    return r


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    d = tmp_path_factory.mktemp("e2e")
    return d, f"sqlite:///{d}/mlflow.db"


def runs_of(uri, experiment="tcp"):
    c = MlflowClient(tracking_uri=uri)
    exp = c.get_experiment_by_name(experiment)
    return c, c.search_runs([exp.experiment_id], max_results=100)


def test_train_prints_thesis_tables_and_logs_one_run(tcp_session, store):
    d, uri = store
    r = tcp_session.run(d, "train", "data=sim_small", f"tracking.uri={uri}", "progress=false")
    out = r.stdout
    assert "Samples per TNUD class (thesis Table 4.1)" in out and "Test RMSE, g (thesis Table 4.3)" in out
    assert "no TNUD" in out
    c, runs = runs_of(uri)
    assert len(runs) == 1
    run = runs[0]
    assert run.info.status == "FINISHED"
    m = run.data.metrics
    for k in ("tnud.all.rmse", "pooled.all.rmse", "tnud.uniform.rmse", "n.test.all"):
        assert k in m and np.isfinite(m[k]), k
    assert m["n.test.uniform"] + m["n.test.non_uniform"] == m["n.test.all"]
    assert run.data.params["tnud.cd_gate"] == "0.5"
    assert run.data.tags["stage.descriptor"] == "Sfta"
    assert "git.commit" in run.data.tags and "data.fingerprint" in run.data.tags
    arts = {a.path for a in c.list_artifacts(run.info.run_id)}
    assert {"config.yaml", "predictions.csv", "tables.txt", "model.npz", "data"} <= arts
    data_arts = {a.path for a in c.list_artifacts(run.info.run_id, "data")}
    assert {"data/contact_sheet.png", "data/acceleration_trace.png"} <= data_arts


def test_multirun_is_one_parent_with_children(tcp_session, store):
    d, uri = store
    tcp_session.run(
        d,
        "train",
        "-m",
        "data=sim_small",
        f"tracking.uri={uri}",
        "tracking.experiment=sweep",
        "progress=false",
        "tnud.cd_gate=0.35,0.4,0.45,0.5",
    )
    c, runs = runs_of(uri, "sweep")
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    assert len(parents) == 1 and len(children) == 4
    assert parents[0].info.status == "FINISHED"
    assert {r.data.tags["mlflow.parentRunId"] for r in children} == {parents[0].info.run_id}
    assert sorted(r.data.params["tnud.cd_gate"] for r in children) == ["0.35", "0.4", "0.45", "0.5"]
    # lower CD gates label more samples non-uniform (the monotonicity behind thesis Table 4.1)
    nu = {
        float(r.data.params["tnud.cd_gate"]): r.data.metrics["n.train.non_uniform"]
        + r.data.metrics["n.test.non_uniform"]
        for r in children
    }
    gates = sorted(nu)
    assert all(nu[a] >= nu[b] for a, b in zip(gates, gates[1:])), nu


def test_failing_child_marks_parent_failed(tcp_exe, store):
    """A console script of its own: the parent run of a sweep that raised is closed FAILED when its process
    exits (an atexit handler of tcp.reporting.tracking.sweep)."""
    d, uri = store
    r = tcp(
        tcp_exe,
        d,
        "train",
        "-m",
        "data=sim_small",
        f"tracking.uri={uri}",
        "tracking.experiment=failing",
        "progress=false",
        "tnud.cd_gate=0.5,-1",
        check=False,
    )
    assert r.returncode != 0
    c, runs = runs_of(uri, "failing")
    parents = [x for x in runs if "mlflow.parentRunId" not in x.data.tags]
    assert len(parents) == 1
    assert parents[0].info.status == "FAILED"


def test_cross_validation_logs_fold_history_and_pooled_out_of_fold_metrics(tcp_session, store, tmp_path):
    """split.folds=3: one MLflow run with fold.* history at steps 0..2, the summary metric computed from the
    pooled out-of-fold predictions (predictions.csv), its interval beside it, the baselines and the noise floor,
    and no model below the floor."""
    import csv

    d, uri = store
    r = tcp_session.run(
        d,
        "train",
        "data=sim_small",
        f"tracking.uri={uri}",
        "tracking.experiment=cv",
        "progress=false",
        "split.folds=3",
        "split.validation_folds=2",
        "intervals.replicates=500",
    )
    assert "Out-of-fold RMSE, g (thesis Table 4.3)" in r.stdout and "split=random, 3 folds" in r.stdout
    c, (run,) = runs_of(uri, "cv")
    m = run.data.metrics
    hist = c.get_metric_history(run.info.run_id, "fold.tnud.all.rmse")
    assert sorted(h.step for h in hist) == [0, 1, 2]
    assert sorted(h.step for h in c.get_metric_history(run.info.run_id, "fold.val.tnud.all.rmse")) == [0, 1, 2]
    assert m["split.folds_total"] == 3 and run.data.tags["split.folds_digest"]
    local = c.download_artifacts(run.info.run_id, "predictions.csv", str(tmp_path))
    with open(local) as f:
        rows = list(csv.DictReader(f))
    y = np.array([float(x["y"]) for x in rows])
    mean = np.array([float(x["mean"]) for x in rows])
    assert len(rows) == m["n.test.all"] == 144  # every sample of sim_small tested exactly once
    frames = {}
    for x in rows:
        frames.setdefault((x["run"], x["frame_id"]), set()).add(x["fold"])
    assert all(len(v) == 1 for v in frames.values())  # a frame's rows are in one fold
    assert m["tnud.all.rmse"] == pytest.approx(np.sqrt(np.mean((y - mean) ** 2)), rel=1e-9)
    assert m["tnud.all.rmse.ci95_low"] < m["tnud.all.rmse"] < m["tnud.all.rmse.ci95_high"]
    for k in (
        "constant.all.rmse",
        "class_constant.all.rmse",
        "persistence.all.rmse",
        "reference.all.rmse",
        "diff.tnud_minus_pooled.all.rmse.ci95_low",
        "tnud.all.skill",
        "floor.rmse",
    ):
        assert k in m and np.isfinite(m[k]), k
    models = [f"{k}.all.rmse" for k in ("tnud", "pooled", "constant", "class_constant", "persistence", "reference")]
    assert all(m[k] > m["floor.rmse"] for k in models), {k: m[k] for k in models}
    assert m["floor.rmse"] > 0 and m["reference.all.rmse"] < m["constant.all.rmse"]


def test_cross_validation_without_tnud_reports_the_pooled_gp_and_no_per_class_baseline(tcp_session, tmp_path):
    r = tcp_session.run(
        tmp_path,
        "train",
        "data=sim_small",
        "tnud=none",
        "tracking=none",
        "progress=false",
        "split.folds=2",
        "intervals.replicates=200",
        f"hydra.run.dir={tmp_path / 'run'}",
    )
    table = r.stdout[r.stdout.index("Out-of-fold RMSE") :]
    assert "  no TNUD " in table and "  constant " in table
    assert "per-class const." not in table and "TNUD - no TNUD" not in table  # one class: nothing to gate or pair
    assert "Mean of the 2 fold RMSEs (pooled.all.rmse)" in table


def test_train_with_the_speed_feature_writes_a_speed_aware_model(tcp_session, tmp_path):
    """features.speed=true (issue 17): the window speed is the last column the GPs are fitted on, the saved model
    names it last and records the training speed range, and `tcp predict` then answers at a planned speed."""
    import csv

    from tcp.model.gated import GatedModel
    from tcp.model.speed import META_KEY

    out = tmp_path / "run"
    r = tcp_session.run(
        tmp_path,
        "train",
        "data=sim_small",
        "features.speed=true",
        "tracking=none",
        "progress=false",
        "intervals.replicates=200",
        f"hydra.run.dir={out}",
    )
    assert "speed input (features.speed=true): the last feature column is the window speed" in r.stdout
    # sim_small drives at one speed: its odometry spread is below SPEED_SD_MIN, and the report says what follows
    assert "the GPs take them as one speed" in r.stdout
    model = GatedModel.load(out / "model.npz")
    assert all(reg.info()["speed_one_speed"] for reg in model.regressors.values())
    names = model.meta["feature_names"]
    assert names[-1] == "speed" and "speed" not in names[:-1] and len(names) == 17  # SFTA's 16, then the speed
    rec = model.meta[META_KEY]
    for name, reg in model.regressors.items():  # every GP of the model was fitted with the speed last
        X = np.asarray(reg.get_state()["X_train"])
        assert X.shape[1] == 17, name
        assert rec["train_min"] <= X[:, -1].min() and X[:, -1].max() <= rec["train_max"], name
    pooled = np.asarray(model.regressors["pooled"].get_state()["X_train"])[:, -1]  # the pooled GP: every training row
    assert (pooled.min(), pooled.max(), pooled.size) == (rec["train_min"], rec["train_max"], rec["n_train"])
    assert 0.1 < rec["train_min"] <= rec["train_max"] < 0.3  # sim_small drives at 0.2 m/s
    with open(out / "predictions.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert all(0.1 < float(x["speed"]) < 0.3 for x in rows)
    import os
    from pathlib import Path

    run = sorted(Path(os.environ["TCP_CACHE_DIR"]).glob("sim/**/run.yaml"))[0].parent  # the simulated run log
    r = tcp_session.run(tmp_path, "predict", "--model", str(out / "model.npz"), str(run), check=False)
    assert r.returncode == 1 and "give it with --speed (m/s)" in r.stderr and "Traceback" not in r.stderr
    r = tcp_session.run(
        tmp_path,
        "predict",
        "--model",
        str(out / "model.npz"),
        str(run),
        "--speed",
        "0.4",
        "--out",
        str(tmp_path / "p.csv"),
        "--no-progress",
    )
    with open(tmp_path / "p.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and {(x["speed"], x["speed_extrapolation"]) for x in rows} == {("0.4", "True")}
    assert "lies outside the training speeds" in r.stderr


@pytest.mark.parametrize(
    "overrides,n_features",
    [
        (("regressor=svgp", "regressor.epochs=3", "regressor.num_inducing=32"), 17),  # the SVGP through the train path
        (("pairing.combine=concat",), 33),  # one sample per frame: both ROIs' 16 SFTA values, then the speed once
        (("pairing.combine=max",), 17),
        (
            ("descriptor=cnn", "descriptor.max_epochs=3", "descriptor.channels=[8,16,16]"),
            9,
        ),  # trained: 8, then the speed
    ],
    ids=["svgp", "concat", "max", "cnn"],
)
def test_the_speed_feature_with_the_svgp_the_cnn_and_one_sample_per_frame(tcp_session, tmp_path, overrides, n_features):
    """features.speed=true beside the other regressor, a trained descriptor (the CNN plugin) and the frame-level
    pairings: the speed is appended once, last, after the descriptor's (combined) features, every GP takes it
    as its speed input, and the saved model answers at a planned speed with the flag set past its training
    speeds."""
    from tcp.model.gated import GatedModel
    from tcp.online.predict import Predictor

    out = tmp_path / "run"
    r = tcp_session.run(
        tmp_path,
        "train",
        "data=sim_small",
        "features.speed=true",
        *overrides,
        "tracking=none",
        "progress=false",
        "intervals.replicates=200",
        f"hydra.run.dir={out}",
    )
    assert "speed_input=True" in r.stdout
    model = GatedModel.load(out / "model.npz")
    names = model.meta["feature_names"]
    assert names[-1] == "speed" and names.count("speed") == 1 and len(names) == n_features
    for name, reg in model.regressors.items():
        assert reg.speed_input and reg.info()["n_features"] == n_features, name
    import os
    from pathlib import Path

    run = sorted(Path(os.environ["TCP_CACHE_DIR"]).glob("sim/**/run.yaml"))[0].parent
    from tcp.data.runlog import read_runlog

    image = read_runlog(run).image_path(0)
    p = Predictor.load(out / "model.npz")
    rec = p.speed_input
    inside, above = p.predict_file(image, speed=(rec.low + rec.high) / 2), p.predict_file(image, speed=0.4)
    assert inside.speed_extrapolation is False and above.speed_extrapolation is True
    assert np.all(np.isfinite(above.mean)) and np.all(above.mean > inside.mean)  # the slope past the range
