"""tcp.reporting.tracking: JobRun round trips through a real SQLite store; Hydra multirun parent/children."""

import math
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest
from mlflow import MlflowClient
from omegaconf import OmegaConf

import tcp
from tcp.cli import hydra_place
from tcp.core import uri
from tcp.core.errors import ConfigError
from tcp.reporting.tracking.job import JobRun
from tcp.reporting.tracking.params import flatten_config
from tcp.reporting.tracking.provenance import provenance
from tcp.core.uri import resolve_uri

PROVENANCE_KEYS = {
    "git.commit",
    "git.dirty",
    "data.fingerprint",
    "version.tcp",
    "version.torch",
    "version.gpytorch",
    "version.numpy",
    "version.opencv",
    "version.mlflow",
    "version.python",
}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """One SQLite store per module: MLflow migrates a new database on first use (seconds)."""
    root = tmp_path_factory.mktemp("mlflow")
    uri = f"sqlite:///{root}/mlflow.db"
    client = MlflowClient(tracking_uri=uri)
    client.search_experiments()  # creates and migrates the database once
    return uri, client, root


def job_cfg(uri, experiment, **extra):
    return OmegaConf.create({"tracking": {"uri": uri, "experiment": experiment}, **extra})


# --------------------------------------------------------------------------------------------------
# JobRun in-process


@pytest.mark.slow  # runs logged to an MLflow store
def test_jobrun_round_trip(store, tmp_path):
    uri, client, root = store
    cfg = job_cfg(uri, "roundtrip", model={"kernel": "rbf", "lengthscale": 0.5})
    table = {"fold": [0, 1, 2], "rmse": [0.25, 0.5, 0.125]}
    extra = tmp_path / "notes.txt"
    extra.write_text("hello")
    with JobRun(cfg, tags={"stage": "unit"}) as run:
        run.log_params(flatten_config(cfg))
        run.log_params({f"p{i}": i for i in range(250)})  # more than one batch of 100
        run.set_tags({"data.fingerprint": "abc123", "bad key!": "v"})
        run.log_metrics({"rmse": 0.25, "r2": float("nan"), "mae": math.inf, "n": 3})
        run.log_metrics({"later": float("-inf")})
        run.log_table(table, "tables/folds.csv")
        run.log_table(pd.DataFrame({"a": [1.5]}), "one.csv")
        run.log_dict({"a": {"b": [1, 2]}}, "cfg.yaml")
        run.log_text("some text", "t/readme.txt")
        run.log_artifact(extra, "files")
        run_id = run.run_id
    assert re.fullmatch(r"[0-9a-f]{32}", run_id)

    got = client.get_run(run_id)
    assert got.info.status == "FINISHED"
    assert got.data.params["model.kernel"] == "rbf"
    assert got.data.params["model.lengthscale"] == "0.5"
    assert got.data.params["p249"] == "249"
    assert len([k for k in got.data.params if re.fullmatch(r"p\d+", k)]) == 250
    assert got.data.tags["stage"] == "unit"
    assert got.data.tags["data.fingerprint"] == "abc123"
    assert got.data.tags["bad key_"] == "v"
    assert "mlflow.parentRunId" not in got.data.tags
    assert got.data.metrics == {"rmse": 0.25, "n": 3.0}
    assert got.data.tags["metrics.nonfinite"] == "later,mae,r2"

    folds = pd.read_csv(client.download_artifacts(run_id, "tables/folds.csv", str(tmp_path)))
    pd.testing.assert_frame_equal(folds, pd.DataFrame(table))

    def artifact_text(path):
        return Path(client.download_artifacts(run_id, path, str(tmp_path))).read_text()

    assert artifact_text("files/notes.txt") == "hello"
    assert artifact_text("t/readme.txt") == "some text"
    assert artifact_text("cfg.yaml").strip() == "a:\n  b:\n  - 1\n  - 2"
    # artifacts of a local SQLite store live beside the database, not in ./mlruns of the CWD
    assert got.info.artifact_uri.startswith((root / "mlartifacts").as_uri())


@pytest.mark.slow  # runs logged to an MLflow store
def test_jobrun_failure_marks_run_failed(store):
    uri, client, _ = store
    with pytest.raises(RuntimeError, match="boom"):
        with JobRun(job_cfg(uri, "failing")) as run:
            raise RuntimeError("boom")
    assert client.get_run(run.run_id).info.status == "FAILED"
    # the fluent stack is clean again: a new run starts without nesting
    with JobRun(job_cfg(uri, "failing")) as again:
        pass
    assert "mlflow.parentRunId" not in client.get_run(again.run_id).data.tags


def test_disabled_tracking_is_a_no_op(tmp_path):
    cfg = OmegaConf.create({"tracking": {"enabled": False, "uri": f"sqlite:///{tmp_path}/x/db.db"}})
    with JobRun(cfg) as run:
        run.log_params({"a": 1})
        run.set_tags({"b": 2})
        run.log_metrics({"c": 3.0})
        run.log_table({"d": [1]}, "t.csv")
        run.log_dict({"e": 1}, "e.json")
        run.log_text("f", "f.txt")
        run.log_artifact(tmp_path, "g")
    assert run.run_id is None
    assert not (tmp_path / "x").exists()


def test_tracking_settings_errors_name_the_key():
    with pytest.raises(ConfigError, match="tracking.enabled"):
        uri.tracking_settings({"enabled": "yes"})
    with pytest.raises(ConfigError, match="tracking.experiment"):
        uri.tracking_settings({"experiment": ""})
    with pytest.raises(ConfigError, match="tracking: expected a mapping"):
        uri.tracking_settings(["uri"])
    assert uri.tracking_settings(None) == uri.TrackingSettings(True, None, "tcp", None)


def test_resolve_uri_default_is_absolute_sqlite_under_outputs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_uri({"uri": None}) == f"sqlite:///{tmp_path.resolve()}/outputs/mlflow.db"
    assert resolve_uri(None).startswith("sqlite:////")
    assert (tmp_path / "outputs").is_dir()
    assert resolve_uri({"uri": "http://localhost:5000"}) == "http://localhost:5000"
    resolve_uri({"uri": f"sqlite:///{tmp_path}/deep/er/m.db"})
    assert (tmp_path / "deep" / "er").is_dir()


# --------------------------------------------------------------------------------------------------
# flatten_config, provenance


def test_flatten_config_nested_with_lists():
    cfg = {
        "a": {"b": {"c": 1}, "lst": [1, 2, {"x": 3}], "empty": {}},
        "top": "v",
        "none": None,
        "bad key": 1.5,
        "hydra": {"run": {"dir": "x"}},
    }
    assert flatten_config(cfg) == {
        "a.b.c": "1",
        "a.lst": "[1, 2, {'x': 3}]",
        "a.empty": "{}",
        "top": "v",
        "none": "None",
        "bad key": "1.5",
    }


def test_flatten_config_resolves_omegaconf_and_drops_hydra():
    cfg = OmegaConf.create(
        {
            "data": {"n": 4, "twice": "${data.n}", "long": "z" * 7000, "bad(key)": True},
            "seq": [1, "${data.n}"],
            "hydra": {"x": "${oc.env:SURELY_NOT_SET_ANYWHERE}"},  # would fail if resolved
        }
    )
    flat = flatten_config(cfg)
    assert flat["data.twice"] == "4"
    assert flat["seq"] == "[1, 4]"
    assert flat["data.bad_key_"] == "True"
    assert len(flat["data.long"]) == 6000
    assert not any(key.startswith("hydra") for key in flat)


def test_provenance_in_this_checkout():
    tags = provenance("fp-1")
    assert set(tags) == PROVENANCE_KEYS
    assert tags["data.fingerprint"] == "fp-1"
    assert tags["version.python"] == ".".join(map(str, sys.version_info[:3]))
    assert tags["version.mlflow"] != "not installed"
    repo = next((p for p in Path(tcp.__file__).resolve().parents if (p / ".git").exists()), None)
    if repo is None:
        pytest.skip("tcp is not installed from a git checkout")
    assert re.fullmatch(r"[0-9a-f]{40}", tags["git.commit"])
    assert tags["git.dirty"] in {"true", "false"}


def test_provenance_outside_a_git_checkout_never_raises(tmp_path, monkeypatch):
    fake_pkg = tmp_path / "site" / "tcp"
    fake_pkg.mkdir(parents=True)
    monkeypatch.setattr(tcp, "__file__", str(fake_pkg / "__init__.py"))
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("GIT_DIR", raising=False)
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))
    tags = provenance(None)
    assert set(tags) == PROVENANCE_KEYS
    assert tags["git.commit"] == "unknown"
    assert tags["data.fingerprint"] == "unknown"
    monkeypatch.setenv("PATH", str(tmp_path))  # no git executable at all
    assert provenance("x")["git.commit"] == "unknown"


# --------------------------------------------------------------------------------------------------
# Hydra multirun: a parent run per sweep, a child per job

APP = """
import hydra
from mlflow import MlflowClient

import tcp.reporting.tracking.job
from tcp.cli.hydra_place import hydra_place


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg):
    if cfg.x == cfg.fail_before_run:
        raise RuntimeError("job failed before its run started")
    with tcp.reporting.tracking.job.JobRun(cfg, place=hydra_place()) as run:
        run.log_metrics({"y": 2.0 * cfg.x})
        parent = MlflowClient(cfg.tracking.uri).get_run(run.parent_run_id)
        run.set_tags({"test.parent_status_at_start": parent.info.status})
        if cfg.x == cfg.fail_in_run:
            raise RuntimeError("job failed inside its run")


if __name__ == "__main__":
    main()
"""

CONFIG = """
x: 0
fail_in_run: -1
fail_before_run: -1
tracking:
  uri: {uri}
  experiment: {experiment}
hydra:
  run:
    dir: {root}/run
  sweep:
    dir: {root}/multirun
    subdir: ${{hydra.job.num}}
  callbacks:
    mlflow:
      _target_: tcp.reporting.tracking.sweep.MlflowSweepCallback
"""


def run_sweep(tmp_path, uri, experiment, *overrides):
    (tmp_path / "conf").mkdir()
    (tmp_path / "conf" / "config.yaml").write_text(
        textwrap.dedent(CONFIG.format(uri=uri, experiment=experiment, root=tmp_path))
    )
    (tmp_path / "app.py").write_text(APP)
    return subprocess.run(
        [sys.executable, "app.py", "-m", "x=1,2,3", *overrides],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )


def sweep_runs(client, experiment):
    exp = client.get_experiment_by_name(experiment)
    runs = client.search_runs([exp.experiment_id])
    parents = [r for r in runs if r.data.tags.get("tcp.sweep") == "true"]
    assert len(parents) == 1, [r.info.run_name for r in runs]
    parent = parents[0]
    children = sorted((r for r in runs if r is not parent), key=lambda r: int(r.data.tags["tcp.job.num"]))
    return parent, children


@pytest.mark.slow  # a Hydra sweep in subprocesses
def test_multirun_parent_with_three_children(store, tmp_path):
    uri, client, _ = store
    done = run_sweep(tmp_path, uri, "sweep_ok")
    assert done.returncode == 0, done.stderr
    parent, children = sweep_runs(client, "sweep_ok")
    assert parent.info.status == "FINISHED"
    assert parent.data.params["hydra.overrides.task"] == "x=1,2,3"
    assert set(provenance(None)) <= set(parent.data.tags)
    id_file = tmp_path / "multirun" / "mlflow_parent_run_id"
    assert id_file.read_text().strip() == parent.info.run_id
    assert len(children) == 3
    for num, child in enumerate(children):
        assert child.data.tags["mlflow.parentRunId"] == parent.info.run_id
        assert child.info.status == "FINISHED"
        assert child.info.run_name == f"{parent.info.run_name}/{num}"
        assert child.data.tags["tcp.job.overrides"] == f"x={num + 1}"
        assert child.data.metrics == {"y": 2.0 * (num + 1)}
        assert child.data.tags["test.parent_status_at_start"] == "RUNNING"


@pytest.mark.slow  # a Hydra sweep in subprocesses
def test_multirun_failing_job_fails_child_and_parent(store, tmp_path):
    uri, client, _ = store
    done = run_sweep(tmp_path, uri, "sweep_fail", "fail_in_run=2")
    assert done.returncode != 0
    assert "job failed inside its run" in done.stderr
    parent, children = sweep_runs(client, "sweep_fail")
    assert parent.info.status == "FAILED"
    # the basic launcher runs the whole batch before the sweeper raises, so x=3 still ran
    assert [c.info.status for c in children] == ["FINISHED", "FAILED", "FINISHED"]
    assert all(c.data.tags["mlflow.parentRunId"] == parent.info.run_id for c in children)
    # the failing child marked the parent FAILED at once, before the next job started
    assert [c.data.tags["test.parent_status_at_start"] for c in children] == ["RUNNING", "RUNNING", "FAILED"]


@pytest.mark.slow  # a Hydra sweep in subprocesses
def test_multirun_under_the_joblib_launcher_one_parent_and_parallel_children(store, tmp_path):
    # the jobs run in worker processes: they find the parent through the sweep dir's id file
    uri, client, _ = store
    done = run_sweep(tmp_path, uri, "sweep_joblib", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    assert done.returncode == 0, done.stderr
    parent, children = sweep_runs(client, "sweep_joblib")
    assert parent.info.status == "FINISHED"
    assert [c.data.tags["tcp.job.overrides"] for c in children] == ["x=1", "x=2", "x=3"]
    for child in children:
        assert child.data.tags["mlflow.parentRunId"] == parent.info.run_id
        assert child.info.status == "FINISHED"
        assert child.data.tags["test.parent_status_at_start"] == "RUNNING"
    assert [c.data.metrics["y"] for c in children] == [2.0, 4.0, 6.0]
    (tmp_path / "f").mkdir()
    failed = run_sweep(tmp_path / "f", uri, "sweep_joblib_fail", "hydra/launcher=joblib", "fail_in_run=2")
    assert failed.returncode != 0 and "job failed inside its run" in failed.stderr
    parent, children = sweep_runs(client, "sweep_joblib_fail")
    assert parent.info.status == "FAILED"
    statuses = {c.data.tags["tcp.job.overrides"]: c.info.status for c in children}
    assert statuses == {"fail_in_run=2,x=1": "FINISHED", "fail_in_run=2,x=2": "FAILED", "fail_in_run=2,x=3": "FINISHED"}
    assert all(c.data.tags["mlflow.parentRunId"] == parent.info.run_id for c in children)


@pytest.mark.slow  # a Hydra sweep in subprocesses
def test_multirun_job_failing_before_its_run_fails_parent_at_exit(store, tmp_path):
    uri, client, _ = store
    done = run_sweep(tmp_path, uri, "sweep_fail_early", "fail_before_run=2")
    assert done.returncode != 0
    parent, children = sweep_runs(client, "sweep_fail_early")
    assert parent.info.status == "FAILED"  # only the atexit safety net could have closed it
    assert [c.data.tags["tcp.job.num"] for c in children] == ["0", "2"]
    assert [c.info.status for c in children] == ["FINISHED", "FINISHED"]


@pytest.mark.slow  # a Hydra sweep in subprocesses
def test_multirun_default_uri_with_chdir_and_relative_sweep_dir(tmp_path):
    """Jobs that chdir into their own folder still find the launch dir's store and parent."""
    done = run_sweep(tmp_path, "null", "sweep_default", "hydra.job.chdir=true", "hydra.sweep.dir=rel/sweep")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "rel" / "sweep" / "mlflow_parent_run_id").is_file()
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/outputs/mlflow.db")
    parent, children = sweep_runs(client, "sweep_default")
    assert parent.info.run_name == "rel/sweep"
    assert parent.info.status == "FINISHED"
    assert [c.info.run_name for c in children] == ["rel/sweep/0", "rel/sweep/1", "rel/sweep/2"]
    assert {c.data.tags["mlflow.parentRunId"] for c in children} == {parent.info.run_id}


def test_launch_dir_does_not_hide_a_broken_hydra(monkeypatch, tmp_path):
    """Only an incomplete Hydra node falls back to the CWD; any other failure (a broken import) propagates."""
    from hydra.core.hydra_config import HydraConfig

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(HydraConfig, "initialized", staticmethod(lambda: True))
    monkeypatch.setattr(HydraConfig, "get", staticmethod(lambda: OmegaConf.create({"job": {}})))
    assert hydra_place.launch_dir() == tmp_path  # initialised without a runtime node: the CWD

    def broken():
        raise ImportError("a Hydra plugin failed to import")

    monkeypatch.setattr(HydraConfig, "get", staticmethod(broken))
    with pytest.raises(ImportError, match="a Hydra plugin failed to import"):
        hydra_place.launch_dir()


def test_logging_a_model_hands_mlflow_the_remembered_distribution_map(monkeypatch):
    """Before MLflow checks a logged model's requirements, tcp.online.serving initialises MLflow's map of import
    names to distributions from tcp.core.cachekey's remembered one: the map then holds tcp's entries and MLflow's
    own extras, the check of the model's requirements passes, MLflow never scans the installed distributions
    itself, and tcp's remembered map (the cache keys') is not changed by MLflow's additions."""
    import importlib_metadata
    from mlflow.utils import requirements_utils as ru

    from tcp.core.cachekey import installed_distributions
    from tcp.online import serving

    before = {k: list(v) for k, v in installed_distributions().items()}

    def scan():
        raise AssertionError("MLflow scanned the installed distributions itself")

    monkeypatch.setattr(ru, "_MODULES_TO_PACKAGES", None)
    monkeypatch.setattr(ru, "_PACKAGES_TO_MODULES", None)
    monkeypatch.setattr(importlib_metadata, "packages_distributions", scan)
    assert serving._hand_mlflow_the_distribution_map() is True
    assert ru.importlib_metadata is importlib_metadata  # put back
    got = ru._MODULES_TO_PACKAGES
    added = {**ru.MLFLOW_MODULES_TO_PACKAGES, **ru.DATABRICKS_MODULES_TO_PACKAGES}
    assert {k: v for k, v in got.items() if k not in added and k != "databricks"} == {
        k: v for k, v in before.items() if k not in added and k != "databricks"
    }
    assert all(got[k] == v for k, v in added.items())
    assert "tcp" in got["tcp"] and "mlflow" in got["mlflow"]
    assert [ru._check_requirement_satisfied(r) for r in serving.pip_requirements()] == [None, None]
    assert installed_distributions() == before
    assert serving._hand_mlflow_the_distribution_map() is False and ru._MODULES_TO_PACKAGES is got  # built: left
