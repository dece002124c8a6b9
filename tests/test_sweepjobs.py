"""A sweep's jobs without a cluster or a store: sacct's output read, the time-limit signal's delay, the manifest's
round trip and its refusals, the failure summary, and ``tcp sweep``'s choice of store. The runs mended from the
jobs' states: tests/test_slurm.py; the same paths on a real cluster: tests/test_sweep_ops.py."""

import json

import pytest

from hydra_plugins.tcp_launcher.tcp_launcher import checked_signal_delay, timeout_signal_delay
from tcp.core.errors import ConfigError, InputError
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
            "14_0|CANCELLED by 0|0:0",
            "14_0.0|CANCELLED|0:9",
            "14_[0-1%1]|CANCELLED by 0|0:0",  # task 1 cancelled while pending, reported as a range with task 0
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
    assert got["14_0"] == JobState("14_0", "CANCELLED", 0, 9) and got["14_1"] == JobState("14_1", "CANCELLED", 0, 0)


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
        (lambda d: d.update(executor="pbs"), "field 'executor': expected slurm or local"),
        (lambda d: d.update(parent_run_id=7), "field 'parent_run_id': expected a string or null"),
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


# -- the scheduler's commands and the local executor's processes -------------------------------------------------


def test_a_scheduler_command_that_is_missing_hangs_or_fails_is_a_sweep_error_naming_it():
    from tcp.reporting.sweepjobs import scheduler_command

    assert scheduler_command(["echo", "12_0|COMPLETED|0:0"], 10).strip() == "12_0|COMPLETED|0:0"
    with pytest.raises(SweepError, match="tcp-no-such-sacct: not found: is SLURM's client on PATH"):
        scheduler_command(["tcp-no-such-sacct", "-j", "1"], 10)
    with pytest.raises(SweepError, match="sleep: no answer from the SLURM controller within 0 s"):
        scheduler_command(["sleep", "5"], 0.2)
    with pytest.raises(SweepError, match=r"sh -c failed \(exit 3\): no such job"):
        scheduler_command(["sh", "-c", "echo no such job >&2; exit 3"], 10)


def test_a_local_job_is_signalled_only_when_its_pid_is_a_live_submitit_process(tmp_path):
    import os

    from tcp.reporting.sweepjobs import _local_job_pid, cancel_jobs, local_states

    m = manifest_in(tmp_path, jobs=((0, "0"), (1, "1"), (2, "12_3"), (3, str(os.getpid()))), executor="local")
    # 0 is the caller's process group, 1 init, 12_3 reads as 123 to int(); this process is no submitit job
    assert [_local_job_pid(m, j.job_id) for j in m.jobs] == [None, None, None, None]
    assert {s.state for s in local_states(m).values()} == {"INTERRUPTED"}  # none alive as a job, none left a result
    assert cancel_jobs(m, {j.job_id: JobState(j.job_id, "RUNNING") for j in m.jobs}) == []  # nothing signalled
