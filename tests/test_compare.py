"""tcp compare against a hand-made MLflow sqlite store (no tcp train): tables, files, errors."""

from __future__ import annotations

import re

import pytest

from tcp.reporting import compare as cmp

pytestmark = pytest.mark.slow  # tcp compare on a sweep logged to an MLflow store

GATES = (0.35, 0.4, 0.45, 0.5)
# per gate: (train u, train nu, test u, test nu, tnud u, tnud nu, tnud all, pooled all)
KNOWN = {
    0.35: (60, 40, 15, 10, 0.1100, 0.3100, 0.2100, 0.2500),
    0.4: (70, 30, 18, 7, 0.1200, 0.3200, 0.1800, 0.2500),
    0.45: (80, 20, 20, 5, 0.1300, 0.3300, 0.1700, 0.2500),
    0.5: (90, 10, 22, 3, 0.1400, 0.3400, 0.1900, 0.2500),
}
DETECTION = {0.35: (0.5, 0.9), 0.5: (0.8, 0.6)}
PREDICTIONS = (
    "run,frame_id,side,s,y,non_uniform,truth_artifact,terrain,mean,std_y,std_f,pooled_mean,pooled_std_y\n"
    "r0,1,left,0.1,0.5,False,False,grass,0.52,0.05,0.04,0.55,0.06\n"
    "r0,2,left,0.2,0.7,True,True,gravel,0.66,0.08,0.07,0.60,0.09\n"
    "r0,3,right,0.3,0.4,False,False,grass,0.41,0.05,0.04,0.45,0.06\n"
    "r0,4,right,0.4,0.9,True,True,gravel,0.85,0.10,0.08,0.80,0.11\n"
)


def _child(client, exp_id, parent_id, gate, kernel="RBFKernel", descriptor="SFTA", vals=None, name=None):
    tags = {"stage.descriptor": descriptor, "stage.kernel": kernel}
    if parent_id:
        tags["mlflow.parentRunId"] = parent_id
    run = client.create_run(exp_id, tags=tags, run_name=name or f"job{gate}")
    rid = run.info.run_id
    for k, v in {"tnud.cd_gate": gate, "tnud.enabled": True, "descriptor._target_": f"tcp.descriptors.{descriptor}",
                 "regressor.kernel._target_": f"gpytorch.kernels.{kernel}"}.items():
        client.log_param(rid, k, str(v))
    tu, tnu, eu, enu, ru, rnu, ra, pa = vals or KNOWN[gate]
    metrics = {"n.train.uniform": tu, "n.train.non_uniform": tnu, "n.test.uniform": eu,
               "n.test.non_uniform": enu, "tnud.uniform.rmse": ru, "tnud.non_uniform.rmse": rnu,
               "tnud.all.rmse": ra, "pooled.all.rmse": pa, "pooled.uniform.rmse": 0.2}
    for g, (prec, rec) in DETECTION.items():
        metrics[f"detection.cd{g:.2f}.precision"] = prec
        metrics[f"detection.cd{g:.2f}.recall"] = rec
    for k, v in metrics.items():
        client.log_metric(rid, k, float(v))
    client.log_text(rid, PREDICTIONS, "predictions.csv")
    client.set_terminated(rid)
    return rid


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from mlflow.tracking import MlflowClient

    d = tmp_path_factory.mktemp("mlstore")
    uri = f"sqlite:///{d / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("sweep", artifact_location=str(d / "artifacts"))
    parent = client.create_run(exp, run_name="parent").info.run_id
    children = {g: _child(client, exp, parent, g) for g in GATES}
    lonely = client.create_run(exp, run_name="lonely").info.run_id
    exp2 = client.create_experiment("kernels", artifact_location=str(d / "artifacts2"))
    _child(client, exp2, None, 0.4, kernel="RBFKernel", vals=(1, 1, 1, 1, 0.1, 0.2, 0.3000, 0.4000), name="a")
    _child(client, exp2, None, 0.4, kernel="MaternKernel", vals=(1, 1, 1, 1, 0.1, 0.2, 0.2500, 0.3500), name="b")
    _child(client, exp2, None, 0.5, kernel="MaternKernel", vals=(1, 1, 1, 1, 0.1, 0.2, 0.2000, 0.3600), name="c")
    return {"uri": uri, "client": client, "parent": parent, "children": children, "lonely": lonely, "dir": d}


def _row(text, title, label):
    """The numbers of one labelled row of the table whose title starts with ``title``."""
    block = text[text.index(title):].split("\n\n", 1)[0]
    for line in block.splitlines():
        if line.strip().startswith(label + " ") or line.strip() == label:
            return line.strip()[len(label):].split()
    raise AssertionError(f"no row {label!r} in\n{block}")


@pytest.fixture(scope="module")
def sweep(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp")
    rc = cmp.main([store["parent"], "--tracking-uri", store["uri"], "--out", str(out)])
    assert rc == 0
    return out


def test_parent_tables(store, sweep):
    text = (sweep / "compare.txt").read_text()
    assert _row(text, "Samples per TNUD class", "CD_gate") == ["0.35", "0.4", "0.45", "0.5"]
    assert _row(text, "Samples per TNUD class", "training uniform") == ["60", "70", "80", "90"]
    assert _row(text, "Samples per TNUD class", "training non-uniform") == ["40", "30", "20", "10"]
    assert _row(text, "Samples per TNUD class", "prediction uniform") == ["15", "18", "20", "22"]
    assert _row(text, "Samples per TNUD class", "prediction non-uniform") == ["10", "7", "5", "3"]
    assert _row(text, "Test RMSE", "TNUD uniform") == ["0.1100", "0.1200", "0.1300", "0.1400"]
    assert _row(text, "Test RMSE", "TNUD non-uniform") == ["0.3100", "0.3200", "0.3300", "0.3400"]
    assert _row(text, "Test RMSE", "TNUD all") == ["0.2100", "0.1800", "0.1700", "0.1900"]
    assert _row(text, "Test RMSE", "no TNUD") == ["0.2500"] * 4
    assert _row(text, "TNUD against", "0.35") == ["0.500", "0.900"]
    assert _row(text, "TNUD against", "0.5") == ["0.800", "0.600"]
    assert "descriptor x kernel" not in text  # all runs share descriptor and kernel
    assert f"best run: job0.45 ({store['children'][0.45]})" in text
    assert "CD_gate 0.45, RMSE 0.1700 g" in text


def test_printed_and_files(store, sweep, capsys, tmp_path):
    rc = cmp.main([store["parent"], "--tracking-uri", store["uri"], "--out", str(tmp_path), "--no-log"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert (tmp_path / "compare.txt").read_text().strip() in printed
    for f in ("compare.txt", "runs.csv", "rmse_vs_cd_gate.png", "prediction_vs_truth_best.png"):
        assert (sweep / f).stat().st_size > 0, f
    assert (sweep / "rmse_vs_cd_gate.png").read_bytes()[:4] == b"\x89PNG"
    runs_csv = (sweep / "runs.csv").read_text().splitlines()
    assert len(runs_csv) == 1 + len(GATES)
    logged = {a.path for a in store["client"].list_artifacts(store["parent"], "compare")}
    assert {"compare/compare.txt", "compare/rmse_vs_cd_gate.png", "compare/prediction_vs_truth_best.png"} <= logged


def test_experiment_descriptor_kernel_table(store, tmp_path, capsys):
    rc = cmp.main(["kernels", "--tracking-uri", store["uri"], "--out", str(tmp_path)])
    assert rc == 0
    text = capsys.readouterr().out
    line = _row(text, "Test RMSE, g, by descriptor x kernel", "descriptor")
    assert line == ["MaternKernel", "RBFKernel"]
    cells = _row(text, "Test RMSE, g, by descriptor x kernel", "SFTA")
    assert cells == ["0.2000@0.5", "/", "0.3500", "0.3000@0.4", "/", "0.4000"]
    assert "Test RMSE, g (thesis Table 4.3) -- SFTA / MaternKernel" in text
    assert (tmp_path / "prediction_vs_truth_best.png").exists()


def test_default_out_folder(store, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    text, out = cmp.compare("kernels", store["uri"])
    assert out == tmp_path.joinpath("outputs", "compare", "kernels").relative_to(tmp_path)
    assert (tmp_path / out / "compare.txt").exists()


def test_errors(store, capsys):
    assert cmp.main(["nosuch", "--tracking-uri", store["uri"]]) == 1
    err = capsys.readouterr().err
    assert "tcp compare: error:" in err and "'nosuch'" in err
    assert re.search(r"experiments: .*kernels.*sweep", err)
    assert cmp.main(["0" * 32, "--tracking-uri", store["uri"]]) == 1
    assert "neither a run id nor an experiment name" in capsys.readouterr().err
    with pytest.raises(cmp.CompareError, match="no child runs"):
        cmp.compare(store["lonely"], store["uri"])
    with pytest.raises(cmp.CompareError, match="no tracking store"):
        cmp.compare("sweep", f"sqlite:///{store['dir'] / 'missing.db'}")
