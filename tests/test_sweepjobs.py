"""A sweep's jobs without a cluster: sacct's output read, the time-limit signal's delay, the manifest's round trip
and its refusals, the runs mended from the jobs' states (again and again: idempotent), a requeued attempt's run,
the failure summary, and ``tcp sweep``'s choice of store. The same paths on a real cluster:
tests/test_sweep_ops.py."""

import json
import shutil

import pytest
from mlflow import MlflowClient

from hydra_plugins.tcp_launcher.tcp_launcher import checked_signal_delay, timeout_signal_delay
from tcp.core.errors import ConfigError, InputError, JobRequeued
from tcp.reporting.sweepjobs import (
    MANIFEST,
    JobRow,
    JobState,
    SweepError,
    SweepJob,
    SweepManifest,
    failure_summary,
    log_tail,
    parse_sacct,
    read_manifest,
    rows_of,
    write_manifest,
)
from tcp.reporting.tracking.collect import checked_uri, find_manifest
from tcp.reporting.tracking.sweep import (
    PARENT_RUN_ID_TAG,
    SLURM_CANCELLED_PENDING_TAG,
    SLURM_EXIT_TAG,
    SLURM_STATE_TAG,
    reconcile_sweep,
    run_statuses,
)

# -- sacct -------------------------------------------------------------------------------------------------------


def test_parse_sacct_expands_pending_array_ranges_and_takes_a_killed_tasks_signal_from_its_step():
    text = "\n".join(
        [
            "12_0|COMPLETED|0:0",
            "12_0.batch|COMPLETED|0:0",
            "12_1|TIMEOUT|0:0",  # SLURM's own line for a job killed at its limit
            "12_1.batch|CANCELLED|0:15",
            "12_1.0|CANCELLED|0:9",
            "12_2|FAILED|1:0",
            "12_2.0|FAILED|1:0",
            "12_3|CANCELLED by 0|0:0",
            "12_[4-6,9%2]|PENDING|0:0",
            "13|RUNNING|0:0",
        ]
    )
    got = parse_sacct(text)
    assert got["12_0"] == JobState("12_0", "COMPLETED", 0, 0) and got["12_0"].ended_well
    assert got["12_1"] == JobState("12_1", "TIMEOUT", 0, 9) and got["12_1"].how() == "TIMEOUT signal 9 (SIGKILL)"
    assert got["12_2"].how() == "FAILED exit 1"
    assert got["12_3"].state == "CANCELLED" and got["12_3"].ended and not got["12_3"].ended_well
    assert [j for j in got if got[j].state == "PENDING"] == ["12_4", "12_5", "12_6", "12_9"]
    assert not got["13"].ended and "12_1.0" not in got


# -- the time-limit signal ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("minutes, delay", [(1, 10), (2, 12), (10, 60), (20, 120), (600, 120)])
def test_the_time_limit_signal_comes_a_tenth_of_the_limit_before_it_10_to_120_s(minutes, delay):
    assert timeout_signal_delay(minutes) == delay
    assert checked_signal_delay(minutes, None) == delay


def test_a_signal_delay_not_below_the_limit_is_refused_naming_both_fields():
    assert checked_signal_delay(1, 59) == 59 and checked_signal_delay(1, 0) == 0
    for bad in (60, 120, -1):
        with pytest.raises(ConfigError, match=r"signal_delay_s=.*timeout_min=1.*0 <= signal_delay_s < 60"):
            checked_signal_delay(1, bad)
    with pytest.raises(ConfigError, match="timeout_min=0"):
        checked_signal_delay(0, None)


# -- the manifest ------------------------------------------------------------------------------------------------


def manifest_in(tmp_path, jobs=((0, "5_0"), (1, "5_1")), uri=None, parent=None, executor="slurm"):
    m = SweepManifest(
        executor=executor,
        sweep_dir=str(tmp_path),
        submitit_folder=str(tmp_path / ".submitit" / "%j"),
        jobs=tuple(SweepJob(n, j, (f"tnud.cd_gate=0.{n + 3}",)) for n, j in jobs),
        tracking_uri=uri,
        parent_run_id=parent,
        submitter_pid=4242,
        timeout_min=20,
        signal_delay_s=120,
    )
    write_manifest(m)
    return m


def test_the_manifest_round_trips_and_is_found_from_the_submitit_folder(tmp_path):
    m = manifest_in(tmp_path)
    assert read_manifest(tmp_path) == m
    (tmp_path / ".submitit").mkdir()
    assert find_manifest(tmp_path / ".submitit") == m and find_manifest(tmp_path / MANIFEST) == m
    assert m.log_path("5_1") == tmp_path / ".submitit" / "5_1" / "5_1_0_log.err"


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("jobs"), "field 'jobs': expected a list"),
        (lambda d: d.update(version=99), "field 'version': expected 1"),
        (lambda d: d["jobs"][1].update(job_id="../../etc"), r"field 'jobs\[1\].job_id': expected a scheduler job id"),
        (lambda d: d["jobs"][0].pop("num"), r"field 'jobs\[0\]'"),
    ],
)
def test_a_damaged_manifest_is_refused_naming_the_file_and_field(tmp_path, edit, message):
    manifest_in(tmp_path)
    data = json.loads((tmp_path / MANIFEST).read_text())
    edit(data)
    (tmp_path / MANIFEST).write_text(json.dumps(data))
    with pytest.raises(InputError, match=message) as e:
        read_manifest(tmp_path)
    assert str(tmp_path / MANIFEST) in str(e.value)


def test_a_folder_without_a_manifest_or_with_broken_json_is_refused(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_manifest(tmp_path)
    (tmp_path / MANIFEST).write_text("{not json")
    with pytest.raises(InputError, match="cannot be read as JSON"):
        read_manifest(tmp_path)


# -- the runs mended ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def migrated_store(tmp_path_factory):
    path = tmp_path_factory.mktemp("mlflow") / "mlflow.db"
    MlflowClient(f"sqlite:///{path}").search_experiments()
    return path


@pytest.fixture
def store(tmp_path, migrated_store):
    shutil.copyfile(migrated_store, tmp_path / "mlflow.db")
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    client = MlflowClient(uri)
    exp = client.create_experiment("sweep")
    parent = client.create_run(exp, tags={"tcp.sweep": "true"}).info.run_id
    return uri, client, exp, parent


def child(client, exp, parent, num, status=None, start_time=None):
    run = client.create_run(
        exp, start_time=start_time, tags={PARENT_RUN_ID_TAG: parent, "tcp.job.num": str(num)}
    ).info.run_id
    if status:
        client.set_terminated(run, status)
    return run


def snapshot(client, exp):
    return sorted(
        (r.info.run_id, r.info.status, r.info.end_time, tuple(sorted(r.data.tags.items())))
        for r in client.search_runs([exp])
    )


def test_a_timeout_that_wrote_its_result_in_the_grace_period_ends_failed_and_a_second_pass_changes_nothing(store):
    uri, client, exp, parent = store
    graced, done = child(client, exp, parent, 0, "FINISHED"), child(client, exp, parent, 1, "FINISHED")
    outcomes = [(0, "7_0", JobState("7_0", "TIMEOUT", 0, 9)), (1, "7_1", JobState("7_1", "COMPLETED", 0, 0))]
    out = reconcile_sweep(uri, parent, outcomes, close_parent=True)
    assert out == {"failed_children": [graced], "never_started": [], "parent": ["FAILED"]}
    tags = client.get_run(graced).data.tags
    assert client.get_run(graced).info.status == "FAILED"
    assert (tags[SLURM_STATE_TAG], tags[SLURM_EXIT_TAG]) == ("TIMEOUT", "0:9")
    assert client.get_run(done).info.status == "FINISHED" and SLURM_STATE_TAG not in client.get_run(done).data.tags
    before = snapshot(client, exp)
    assert reconcile_sweep(uri, parent, outcomes, close_parent=True) == {
        "failed_children": [],
        "never_started": [],
        "parent": [],
    }
    assert snapshot(client, exp) == before


def test_an_operator_cancel_ends_runs_and_parent_killed_and_lists_the_pending_job(store):
    uri, client, exp, parent = store
    running = child(client, exp, parent, 0)
    out = reconcile_sweep(
        uri,
        parent,
        [(0, "8_0", "CANCELLED by 0"), (1, "8_1", "CANCELLED")],
        cancelled_by_operator=True,
    )
    assert out["failed_children"] == [running] and out["never_started"] == ["1:8_1:CANCELLED"]
    assert client.get_run(running).info.status == "KILLED"
    p = client.get_run(parent)
    assert p.info.status == "KILLED" and p.data.tags[SLURM_CANCELLED_PENDING_TAG] == "1:8_1:CANCELLED"


def test_jobs_still_running_are_left_alone_and_the_parent_closes_once_all_ended_well(store):
    uri, client, exp, parent = store
    runs = [child(client, exp, parent, 0, "FINISHED"), child(client, exp, parent, 1)]
    partial = [(0, "9_0", "COMPLETED"), (1, "9_1", "RUNNING")]
    assert reconcile_sweep(uri, parent, partial, close_parent=True)["parent"] == []
    assert client.get_run(runs[1]).info.status == "RUNNING" and client.get_run(parent).info.status == "RUNNING"
    client.set_terminated(runs[1], "FINISHED")
    out = reconcile_sweep(uri, parent, [(0, "9_0", "COMPLETED"), (1, "9_1", "COMPLETED")], close_parent=True)
    assert out == {"failed_children": [], "never_started": [], "parent": ["FINISHED"]}
    assert run_statuses(uri, parent) == {0: "FINISHED", 1: "FINISHED"}


def test_a_requeued_jobs_forgotten_attempt_ends_killed_and_its_newest_run_decides(store):
    uri, client, exp, parent = store
    first = child(client, exp, parent, 0, start_time=1_000)  # killed while it was requeued, never closed
    second = child(client, exp, parent, 0, "FINISHED", start_time=2_000)
    out = reconcile_sweep(uri, parent, [(0, "3", "COMPLETED")], close_parent=True)
    assert out["failed_children"] == [first] and out["parent"] == ["FINISHED"]
    assert client.get_run(first).info.status == "KILLED"
    assert client.get_run(first).data.tags[SLURM_STATE_TAG] == "REQUEUED"
    assert client.get_run(second).info.status == "FINISHED" and run_statuses(uri, parent) == {0: "FINISHED"}


def test_a_job_requeued_inside_its_run_ends_that_run_killed_and_leaves_the_parent(store, tmp_path):
    from tcp.core.jobplace import JobPlace
    from tcp.reporting.tracking.job import JobRun
    from tcp.reporting.tracking.sweep import PARENT_RUN_ID_FILE

    uri, client, exp, parent = store
    sweep_dir = tmp_path / "sweep"
    sweep_dir.mkdir()
    (sweep_dir / PARENT_RUN_ID_FILE).write_text(parent)
    place = JobPlace(launch_dir=tmp_path, output_dir=sweep_dir / "0", sweep=(sweep_dir, "0", "tnud.cd_gate=0.4"))
    with pytest.raises(JobRequeued), JobRun({"tracking": {"uri": uri}}, place=place):
        raise JobRequeued("SLURM requeued this job")
    (run,) = [r for r in client.search_runs([exp]) if r.info.run_id != parent]
    assert run.info.status == "KILLED" and run.data.tags[SLURM_STATE_TAG] == "REQUEUED"
    assert client.get_run(parent).info.status == "RUNNING"


# -- the summary -------------------------------------------------------------------------------------------------


def test_the_failure_summary_lists_every_failed_job_with_its_state_and_its_logs_last_lines(tmp_path):
    m = manifest_in(tmp_path, jobs=((0, "5_0"), (1, "5_1"), (2, "5_2")))
    log = m.log_path("5_1")
    log.parent.mkdir(parents=True)
    log.write_text("\n".join(f"line {k}" for k in range(10)) + "\n\n   \n")
    states = {
        "5_0": JobState("5_0", "COMPLETED", 0, 0),
        "5_1": JobState("5_1", "OUT_OF_MEMORY", 0, 9),
        "5_2": JobState("5_2", "COMPLETED", 0, 0),
    }
    rows = rows_of(m, states, {2: "FAILED"})
    assert [r.failed for r in rows] == [False, True, True]
    text = failure_summary(m.sweep_dir, rows)
    lines = text.splitlines()
    assert lines[0] == f"sweep {tmp_path}: 3 jobs: 2 COMPLETED, 1 OUT_OF_MEMORY"
    assert lines[1] == "  #1 5_1: OUT_OF_MEMORY signal 9 (SIGKILL)  [tnud.cd_gate=0.4]"
    assert lines[2:7] == [f"      | line {k}" for k in range(5, 10)]
    assert lines[7] == "  #2 5_2: COMPLETED, run FAILED  [tnud.cd_gate=0.5]" and len(lines) == 8
    assert "Traceback" not in text
    assert log_tail(tmp_path / "missing.err") == []
    assert JobRow(m.jobs[0], states["5_0"]).failed is False


# -- tcp sweep's store -------------------------------------------------------------------------------------------


def test_tcp_sweep_uses_only_the_store_the_user_names_and_refuses_another(tmp_path, monkeypatch):
    uri = f"sqlite:///{tmp_path}/outputs/mlflow.db"
    m = manifest_in(tmp_path, uri=uri, parent="abc")
    monkeypatch.chdir(tmp_path)
    assert checked_uri(m, None) == uri and checked_uri(m, uri) == uri
    with pytest.raises(SweepError, match=f"logged to {uri}, not sqlite:////elsewhere.db.*--tracking-uri {uri}"):
        checked_uri(m, "sqlite:////elsewhere.db")
    (tmp_path / "untracked").mkdir()
    assert checked_uri(manifest_in(tmp_path / "untracked"), "sqlite:////elsewhere.db") is None  # logged nothing
