"""Searches (hydra/sweeper=optuna, issue 33): a study on data=sim_small end to end, its resume, a failed trial, an
interrupt, the refusals, MLflow's parent and child runs, and that no trial's objective reads a test row.

The studies run in this process (tcp.cli.main, the basic launcher): the test-row check replaces the outer test
rows' targets with noise through tcp.experiment.cross_validate, which the experiment calls by that name."""

import json
import math
from pathlib import Path

import numpy as np
import optuna
import pytest
from mlflow import MlflowClient
from optuna.trial import TrialState

from tcp.cli import main
from tcp.core.errors import ConfigError

pytestmark = pytest.mark.search

# small fits: what is tested is the search, not the GPs
QUICK = [
    "data=sim_small",
    "progress=false",
    "regressor.max_iter=15",
    "intervals.replicates=200",
    "report_cd_gates=[0.5]",
    "split.validation_folds=2",
]
SPACE = ["hydra/sweeper=optuna", "tnud.cd_gate=interval(0.35,0.55)"]  # a sweep on the command line is searched


def search(tmp, *extra, trials=2, name="s", uri=None):
    """One `tcp train -m` search in ``tmp``: its exit code and its summary (search.json)."""
    sweep = tmp / f"sweep-{name}"
    tracking = [f"tracking.uri={uri}"] if uri else ["tracking=none"]
    code = main(
        [
            "train",
            "-m",
            *QUICK,
            *SPACE,
            *tracking,
            f"hydra.sweeper.n_trials={trials}",
            f"hydra.sweeper.storage=sqlite:///{tmp}/optuna.db",
            "hydra.sweeper.study_name=study",
            f"hydra.sweep.dir={sweep}",
            *extra,
        ]
    )
    summary = sweep / "search.json"
    return code, json.loads(summary.read_text()) if summary.exists() else None


def stored(tmp):
    return optuna.load_study(study_name="study", storage=f"sqlite:///{tmp}/optuna.db").get_trials()


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A study of three trials (the first, enqueued, refused by its job: CD gate -1), logged to MLflow; then the
    same command again with one more trial (not tracked, to keep the test short)."""
    import os

    tmp = tmp_path_factory.mktemp("search")
    old = os.getcwd()
    os.chdir(tmp)
    uri = f"sqlite:///{tmp}/mlflow.db"
    try:
        first = search(tmp, "hydra.sweeper.enqueue=[{tnud.cd_gate:-1.0}]", trials=3, name="a", uri=uri)
        after_first = stored(tmp)
        second = search(tmp, "hydra.sweeper.enqueue=[{tnud.cd_gate:-1.0}]", trials=1, name="b")
    finally:
        os.chdir(old)
    return tmp, uri, first, after_first, second


def test_a_study_runs_end_to_end_and_a_failed_trial_is_recorded_and_the_study_goes_on(study):
    tmp, uri, (code, summary), trials, _ = study
    assert code == 0
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.COMPLETE, TrialState.COMPLETE]
    assert "tnud.cd_gate" in trials[0].user_attrs["error"]  # the job's refusal, in one line
    assert trials[0].params["tnud.cd_gate"] == -1.0
    for t in trials[1:]:
        assert 0.35 <= t.params["tnud.cd_gate"] <= 0.55 and math.isfinite(t.value)
    best = min(trials[1:], key=lambda t: t.value)
    assert summary["best"]["number"] == best.number
    test = summary["test"]  # the refit of the best, scored once on the test rows, with its interval
    assert test["metric"] == "tnud.all.rmse" and test["low"] <= test["value"] <= test["high"]
    assert summary["counts"] == {"COMPLETE": 2, "FAIL": 1}


def test_rerunning_the_command_resumes_the_study_and_adds_trials(study):
    tmp, _, _, first, (code, summary) = study
    assert code == 0
    trials = stored(tmp)
    assert len(trials) == 4 and [t.number for t in trials] == [0, 1, 2, 3]
    assert [t.params for t in trials[:3]] == [t.params for t in first]  # the earlier trials kept as they were
    assert trials[3].state == TrialState.COMPLETE
    assert trials[3].params != trials[1].params  # a resumed sampler does not replay the first draws
    assert [t["number"] for t in summary["trials"]] == [3]
    assert summary["settings"]["seed"] == 0


def test_the_study_and_its_trials_are_parent_and_child_runs_in_mlflow(study):
    tmp, uri, (_, summary), trials, _ = study
    c = MlflowClient(tracking_uri=uri)
    runs = c.search_runs([c.get_experiment_by_name("tcp").experiment_id], max_results=100)
    parents = sorted((r for r in runs if "mlflow.parentRunId" not in r.data.tags), key=lambda r: r.info.start_time)
    assert len(parents) == 1  # the study's first command (the second, resuming it, was not tracked)
    p = parents[0]
    assert p.info.status == "FINISHED" and p.info.run_name == "study study"
    assert p.data.params["search.sampler"] == "tpe" and p.data.params["search.seed"] == "0"
    assert p.data.params["search.space.tnud.cd_gate"] == "interval(0.35, 0.55)"
    assert p.data.metrics["search.best_value"] == pytest.approx(summary["best"]["value"])
    assert p.data.metrics["search.test.value"] == pytest.approx(summary["test"]["value"])
    assert p.data.tags["search.best_params"].startswith("tnud.cd_gate=")
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == p.info.run_id]
    by_trial = {int(r.data.tags["tcp.search.trial"]): r for r in children if "tcp.search.trial" in r.data.tags}
    assert sorted(by_trial) == [0, 1, 2]
    assert by_trial[0].info.status == "FAILED" and by_trial[0].data.tags["tcp.search.state"] == "FAIL"
    assert by_trial[0].info.run_name == "trial 0: tnud.cd_gate=-1"
    for n in (1, 2):
        r, t = by_trial[n], trials[n]
        assert r.info.status == "FINISHED" and r.data.tags["tcp.search.state"] == "COMPLETE"
        assert r.data.metrics["search.validation"] == pytest.approx(t.value)
        assert r.info.run_name == f"trial {n}: tnud.cd_gate={t.params['tnud.cd_gate']:.4g}"
    refits = [r for r in children if r.data.tags.get("tcp.search.refit") == "true"]
    assert len(refits) == 1 and refits[0].info.run_name == f"refit of trial {summary['best']['number']}"


def test_no_trial_objective_reads_a_test_row(tmp_path, monkeypatch):
    """The outer test rows' targets replaced with noise: every trial's value and the chosen setting unchanged,
    the refit's test figure changed (the noise reached the test rows)."""
    import dataclasses

    import tcp.experiment

    monkeypatch.chdir(tmp_path)
    real = tcp.experiment.cross_validate
    plain, noisy = tmp_path / "plain", tmp_path / "noisy"
    plain.mkdir(), noisy.mkdir()
    assert search(plain, trials=2)[0] == 0

    def noisy_test_rows(f):
        assert len(f.folds) == 1
        y = f.samples.y.copy()
        test = f.folds[0].test
        y[test] = np.random.default_rng(1).normal(5.0, 3.0, int(test.sum()))
        return real(dataclasses.replace(f, samples=dataclasses.replace(f.samples, y=y)))

    monkeypatch.setattr(tcp.experiment, "cross_validate", noisy_test_rows)
    code, summary = search(noisy, trials=2)
    assert code == 0
    a, b = stored(plain), stored(noisy)
    assert [(t.params, t.value) for t in a] == [(t.params, t.value) for t in b]
    plain_summary = json.loads((plain / "sweep-s" / "search.json").read_text())
    assert summary["best"] == plain_summary["best"]
    assert abs(summary["test"]["value"] - plain_summary["test"]["value"]) > 1.0


def test_an_interrupt_leaves_no_trial_running(tmp_path, monkeypatch):
    import tcp.experiment

    def interrupted(f):
        raise KeyboardInterrupt

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(tcp.experiment, "cross_validate", interrupted)
    with pytest.raises(KeyboardInterrupt):
        search(tmp_path, trials=2)
    trials = stored(tmp_path)
    assert [t.state for t in trials] == [TrialState.FAIL]
    assert trials[0].user_attrs["error"] == "interrupted: KeyboardInterrupt"


@pytest.mark.parametrize(
    "override, field",
    [("split.validation_folds=0", "split.validation_folds=0"), ("split.folds=3", "split.folds=3")],
)
def test_a_search_without_validation_folds_or_on_k_outer_folds_is_refused_naming_the_field(
    tmp_path, monkeypatch, capsys, override, field
):
    monkeypatch.chdir(tmp_path)
    code, summary = search(tmp_path, override)
    assert code == 1 and summary is None
    assert field in capsys.readouterr().err
    assert not (tmp_path / "optuna.db").exists()  # refused before any study


def test_the_sweep_syntax_maps_to_optuna_distributions():
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

    from tcp.search.space import distribution, parse_space, trial_overrides

    def of(text):
        return distribution("k", OverridesParser.create().parse_override(f"k={text}").value())

    assert of("interval(0.3, 0.6)") == FloatDistribution(0.3, 0.6)
    assert of("tag(log, interval(1e-3, 1))") == FloatDistribution(1e-3, 1.0, log=True)
    assert of("tag(int, interval(2, 9))") == IntDistribution(2, 9)
    assert of("range(1, 10, 3)") == IntDistribution(1, 7, step=3)
    assert of("choice(rbf, matern52)") == CategoricalDistribution(["rbf", "matern52"])
    with pytest.raises(ConfigError, match="expected low > 0"):
        of("tag(log, interval(0, 1))")
    space = parse_space({"regressor/kernel": "choice(rbf,rq)"}, ["data=sim_small"], None)
    assert trial_overrides(space, {"regressor/kernel": "rq"}) == ["data=sim_small", "regressor/kernel=rq"]
    with pytest.raises(ConfigError, match="split.folds is searched"):
        parse_space({"split.folds": "choice(2,3)"}, [], None)


def test_the_default_storage_lies_beside_the_tracking_database(tmp_path):
    from tcp.search.study import default_storage

    assert default_storage(f"sqlite:///{tmp_path}/db/mlflow.db", tmp_path) == f"sqlite:///{tmp_path}/db/optuna.db"
    assert default_storage("http://127.0.0.1:5000", tmp_path) == f"sqlite:///{tmp_path}/outputs/optuna.db"
    assert Path(tmp_path / "outputs").is_dir()


def test_the_same_command_names_the_same_study_and_another_space_another():
    from tcp.search.space import parse_space
    from tcp.search.study import default_study_name

    a = parse_space({"tnud.cd_gate": "interval(0.3,0.6)"}, ["data=sim_small"], None)
    b = parse_space({"tnud.cd_gate": "interval(0.3,0.5)"}, ["data=sim_small"], None)
    assert default_study_name(a, "tnud_kernel") == default_study_name(a, "tnud_kernel")
    assert default_study_name(a, "tnud_kernel").startswith("tnud_kernel-")
    assert default_study_name(a, "tnud_kernel") != default_study_name(b, "tnud_kernel")
