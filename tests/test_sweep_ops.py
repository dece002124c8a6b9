"""Sweeps that survive their operator, on the real single-node SLURM cluster (scripts/slurm_cluster.py): a job at
its one-minute limit, SIGTERM and SIGINT to the submitter, ``tcp sweep status|collect|cancel`` after the submitter
was killed, a cancelled eight-job array, and a requeue on preemption.

These tests wait on the scheduler for minutes, not on the CPU: they are marked ``cluster_ops`` and run as their
own timed step of ``.ci/run`` (``make test-cluster``, concurrently), not inside ``make test`` (docs/testing.md).
Without a cluster they skip (under ``CI=true`` they fail), as tests/test_slurm.py's do.
"""

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
from mlflow import MlflowClient

from tcp.reporting.sweepjobs import MANIFEST
from tcp.reporting.tracking.sweep import PARENT_RUN_ID_TAG, SLURM_CANCELLED_PENDING_TAG, SLURM_STATE_TAG
from tests.test_slurm import SLURM, cluster_environment, running_child_job, running_child_jobs, sacct_states

pytestmark = pytest.mark.cluster_ops

BASE = SLURM[:3]  # submitit_slurm, one CPU and 2 GB a job; each test sets its own time limit
LONG = "data=sim_default"  # on an empty cache a job simulates 1,300 frames first: minutes, time to act on it


@pytest.fixture(scope="module")
def cluster():
    return cluster_environment()


@pytest.fixture(autouse=True)
def cancel_what_is_left(tmp_path):
    """After each test, whatever it left on the cluster (a failed test, a sweep left running) is cancelled, so that
    the next test finds the node's CPUs free."""
    yield
    for manifest in (tmp_path / "outputs" / "multirun").glob(f"*/{MANIFEST}"):
        jobs = [job["job_id"] for job in json.loads(manifest.read_text())["jobs"]]
        subprocess.run(["scancel", *jobs], capture_output=True, timeout=60, env={**os.environ, **cluster_environment()})


def start_sweep(tcp_exe, cwd: Path, env, *overrides) -> subprocess.Popen:
    """``tcp train -m`` in the background, its output in ``cwd/sweep.out`` and ``cwd/sweep.err``, on an empty
    cache of its own (the jobs simulate their data inside their runs)."""
    env = {**env, "TCP_CACHE_DIR": str(cwd / "cache")}
    with open(cwd / "sweep.out", "w") as out, open(cwd / "sweep.err", "w") as err:
        proc = subprocess.Popen(
            [tcp_exe, "train", "-m", "progress=false", *BASE, *overrides], cwd=cwd, env=env, stdout=out, stderr=err
        )
    proc.err_path = cwd / "sweep.err"  # type: ignore[attr-defined]
    return proc


def wait_for(what: str, check, timeout_s: float, proc: subprocess.Popen | None = None, poll_s: float = 0.5):
    """Poll ``check()`` until it returns something truthy; fail naming ``what`` (with the sweep's stderr)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            got = check()
        except Exception:  # a store being created, a manifest being written
            got = None
        if got:
            return got
        if proc is not None and proc.poll() is not None:
            break
        time.sleep(poll_s)
    err, code = "", None
    if proc is not None:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        err, code = proc.err_path.read_text()[-3000:], proc.returncode
    pytest.fail(f"{what}: not within {timeout_s:.0f} s (sweep exit {code}):\n{err}")


def child_running(cwd: Path) -> str | None:
    return running_child_job(cwd / "outputs" / "mlflow.db")


def sweep_dir(cwd: Path) -> Path:
    (manifest,) = (cwd / "outputs" / "multirun").glob(f"*/{MANIFEST}")  # outputs/multirun/<date>_<time>/
    return manifest.parent


def finish(proc: subprocess.Popen, timeout_s: float) -> tuple[int, str]:
    try:
        proc.wait(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, proc.err_path.read_text()


def runs(cwd: Path):
    client = MlflowClient(f"sqlite:///{cwd}/outputs/mlflow.db")
    every = client.search_runs([e.experiment_id for e in client.search_experiments()])
    parents = [r for r in every if PARENT_RUN_ID_TAG not in r.data.tags]
    children = sorted(
        (r for r in every if PARENT_RUN_ID_TAG in r.data.tags),
        key=lambda r: (int(r.data.tags["tcp.job.num"]), r.info.start_time),
    )
    return client, parents, children


def squeue_reason(env, job: str) -> str:
    out = subprocess.run(
        ["squeue", "-h", "-j", job, "-o", "%T %r"], env=env, capture_output=True, text=True, timeout=30
    )
    return out.stdout.strip()


def tcp_sweep(tcp_exe, cwd, env, *args):
    return subprocess.run([tcp_exe, "sweep", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=180)


# -- 1. time limits ----------------------------------------------------------------------------------------------


def test_a_job_at_its_one_minute_limit_ends_timeout_in_sacct_mlflow_the_exit_status_and_the_summary(
    cluster, tcp_exe, tmp_path
):
    proc = start_sweep(tcp_exe, tmp_path, cluster, LONG, "tnud.cd_gate=0.4", "hydra.launcher.timeout_min=1")
    code, err = finish(proc, 400)
    assert code == 1, err[-3000:]
    assert "1 job: 1 TIMEOUT" in err and "#0" in err and "Traceback" not in err
    manifest = json.loads((sweep_dir(tmp_path) / MANIFEST).read_text())
    assert (manifest["timeout_min"], manifest["signal_delay_s"]) == (1, 10)  # a tenth of the limit, at least 10 s
    _, (parent,), (run,) = runs(tmp_path)
    assert run.info.status == "FAILED" and run.data.tags[SLURM_STATE_TAG] == "TIMEOUT"
    assert parent.info.status == "FAILED"
    assert sacct_states(cluster, [run.data.tags["tcp.slurm.job_id"]]) == {run.data.tags["tcp.slurm.job_id"]: "TIMEOUT"}
    # the signal came 10 s before the limit, not at the start: the job ran on past it, until SLURM ended it
    assert (run.info.end_time - run.info.start_time) / 1000 > 45
    (job_log,) = sweep_dir(tmp_path).glob("0/*.log")
    assert "SLURM's time-limit signal: this job ends at its limit in about 10 s" in job_log.read_text()


def test_a_signal_delay_not_below_the_limit_is_refused_before_anything_is_submitted(cluster, tcp_exe, tmp_path):
    proc = start_sweep(
        tcp_exe, tmp_path, cluster, "data=sim_small", "hydra.launcher.timeout_min=1", "hydra.launcher.signal_delay_s=60"
    )
    code, err = finish(proc, 120)
    assert code == 1 and "signal_delay_s=60" in err and "timeout_min=1" in err
    assert not list((tmp_path / "outputs" / "multirun").glob(f"*/{MANIFEST}"))  # nothing submitted


def test_requeue_on_preemption_is_an_option_that_reruns_the_job_and_ends_the_first_attempt_killed(
    cluster, tcp_exe, tmp_path
):
    proc = start_sweep(
        tcp_exe,
        tmp_path,
        cluster,
        "data=sim_small",
        "tnud.cd_gate=0.4",
        "hydra.launcher.timeout_min=20",
        "hydra.launcher.max_num_timeout=1",
    )
    job = wait_for("job 0 RUNNING with its run", lambda: child_running(tmp_path), 300, proc)
    for sig in ("SIGTERM", "USR2"):  # what a preemption sends (submitit's own test of it does the same)
        subprocess.run(["scancel", job, "--signal", sig], env=cluster, check=True)
    # SLURM holds a requeued job back about two minutes (squeue's reason: BeginTime); the admin's StartTime=now
    # lets it go at once
    wait_for("the job requeued and held", lambda: squeue_reason(cluster, job) == "PENDING BeginTime", 120, proc)
    subprocess.run(["scontrol", "update", f"JobId={job}", "StartTime=now"], env=cluster, check=True)
    code, err = finish(proc, 400)
    assert code == 0, err[-3000:]
    _, (parent,), children = runs(tmp_path)
    assert [(c.info.status, c.data.tags.get(SLURM_STATE_TAG)) for c in children] == [
        ("KILLED", "REQUEUED"),
        ("FINISHED", None),
    ]
    assert parent.info.status == "FINISHED" and sacct_states(cluster, [job]) == {job: "COMPLETED"}


# -- 2. killing the sweep command --------------------------------------------------------------------------------


def test_sigterm_to_the_submitter_cancels_its_array_closes_every_run_and_exits_143(cluster, tcp_exe, tmp_path):
    proc = start_sweep(tcp_exe, tmp_path, cluster, LONG, "tnud.cd_gate=0.4,0.5", "hydra.launcher.timeout_min=20")
    job = wait_for("a job RUNNING with its run", lambda: child_running(tmp_path), 300, proc)
    sent = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    code, err = finish(proc, 120)
    took = time.monotonic() - sent
    assert code == 143, err[-3000:]
    assert took < 30, f"{took:.0f} s from SIGTERM to exit"
    assert "SIGTERM: cancelled" in err and "2 jobs: 2 CANCELLED" in err and "Traceback" not in err
    array = job.split("_")[0]
    assert set(sacct_states(cluster, [f"{array}_0", f"{array}_1"]).values()) == {"CANCELLED"}
    _, (parent,), children = runs(tmp_path)
    assert parent.info.status == "KILLED"
    assert children and {(c.info.status, c.data.tags[SLURM_STATE_TAG]) for c in children} == {("KILLED", "CANCELLED")}
    if len(children) == 1:  # the other was still pending: it is listed on the parent
        assert parent.data.tags[SLURM_CANCELLED_PENDING_TAG].endswith("CANCELLED")


def test_sigint_with_on_interrupt_leave_keeps_the_jobs_and_tcp_sweep_cancel_ends_them(cluster, tcp_exe, tmp_path):
    proc = start_sweep(
        tcp_exe,
        tmp_path,
        cluster,
        LONG,
        "tnud.cd_gate=0.4,0.5",
        "hydra.launcher.timeout_min=20",
        "hydra.launcher.on_interrupt=leave",
    )
    wait_for("a job RUNNING with its run", lambda: child_running(tmp_path), 300, proc)
    proc.send_signal(signal.SIGINT)
    code, err = finish(proc, 60)
    assert code == 130, err[-3000:]
    where = sweep_dir(tmp_path)
    assert f"tcp sweep collect {where}" in err and "Traceback" not in err
    _, (parent,), _ = runs(tmp_path)
    assert parent.info.status == "RUNNING"  # left for tcp sweep collect, not closed at exit

    status = tcp_sweep(tcp_exe, tmp_path, cluster, "status", str(where))
    assert status.returncode == 3, status.stdout + status.stderr  # not ended yet
    assert "RUNNING" in status.stdout or "RUNNING" in status.stderr

    cancelled = tcp_sweep(tcp_exe, tmp_path, cluster, "cancel", str(where))
    assert cancelled.returncode == 1 and "cancelled 2 jobs" in cancelled.stderr, cancelled.stderr
    _, (parent,), children = runs(tmp_path)
    assert parent.info.status == "KILLED"
    assert {(c.info.status, c.data.tags[SLURM_STATE_TAG]) for c in children} == {("KILLED", "CANCELLED")}


# -- 3. collecting a sweep later; a fast return ------------------------------------------------------------------


def test_collect_after_the_submitter_was_killed_mends_the_runs_and_a_second_collect_changes_nothing(
    cluster, tcp_exe, tmp_path
):
    proc = start_sweep(
        tcp_exe, tmp_path, cluster, "data=sim_small", "tnud.cd_gate=0.4,0.5", "hydra.launcher.timeout_min=20"
    )
    wait_for("both jobs RUNNING", lambda: len(running_children(tmp_path)) == 2, 300, proc)
    proc.send_signal(signal.SIGKILL)  # the submitter is gone: nothing closes what the jobs leave
    proc.wait()
    where = sweep_dir(tmp_path)
    killed = running_children(tmp_path)[1]
    subprocess.run(["scancel", killed], env=cluster, check=True)  # its run stays RUNNING
    array = killed.split("_")[0]
    wait_for("job 0 ended", lambda: sacct_states(cluster, [f"{array}_0"])[f"{array}_0"] == "COMPLETED", 300)

    wrong = tcp_sweep(tcp_exe, tmp_path, cluster, "status", str(where), "--tracking-uri", "sqlite:////nowhere.db")
    assert wrong.returncode == 1 and f"sqlite:///{tmp_path}/outputs/mlflow.db" in wrong.stderr
    status = tcp_sweep(tcp_exe, tmp_path, cluster, "status", str(where))
    assert status.returncode == 1
    rows = {line.split()[0]: line for line in status.stderr.splitlines() if line.startswith("#")}
    assert re.match(r"#0 +\S+ +COMPLETED +FINISHED ", rows["#0"]) and re.match(
        r"#1 +\S+ +CANCELLED.* RUNNING ", rows["#1"]
    )

    first = tcp_sweep(tcp_exe, tmp_path, cluster, "collect", str(where))
    assert first.returncode == 1 and "mended 1 run; parent run FAILED" in first.stderr, first.stderr
    client, (parent,), children = runs(tmp_path)
    assert [(c.info.status, c.data.tags.get(SLURM_STATE_TAG)) for c in children] == [
        ("FINISHED", None),
        ("FAILED", "CANCELLED"),
    ]
    assert parent.info.status == "FAILED"
    before = [(r.info.run_id, r.info.status, r.info.end_time, sorted(r.data.tags.items())) for r in [parent, *children]]
    second = tcp_sweep(tcp_exe, tmp_path, cluster, "collect", str(where))
    assert second.returncode == 1 and "nothing to mend" in second.stderr
    _, (parent,), children = runs(tmp_path)
    after = [(r.info.run_id, r.info.status, r.info.end_time, sorted(r.data.tags.items())) for r in [parent, *children]]
    assert after == before


def running_children(cwd: Path) -> list[str]:
    return running_child_jobs(cwd / "outputs" / "mlflow.db")


def test_a_cancelled_eight_job_array_returns_within_15_s_with_every_job_in_the_summary(cluster, tcp_exe, tmp_path):
    gates = ",".join(f"0.{k}" for k in range(30, 38))
    proc = start_sweep(tcp_exe, tmp_path, cluster, LONG, f"tnud.cd_gate={gates}", "hydra.launcher.timeout_min=20")
    job = wait_for("a job RUNNING with its run", lambda: child_running(tmp_path), 300, proc)
    cancelled = time.monotonic()
    subprocess.run(["scancel", job.split("_")[0]], env=cluster, check=True)
    code, err = finish(proc, 120)
    took = time.monotonic() - cancelled
    assert code == 1, err[-3000:]
    assert took <= 15, f"{took:.1f} s from scancel to the command's exit"
    assert "8 jobs: 8 CANCELLED" in err and "Traceback" not in err
    assert sorted(line.split()[0] for line in err.splitlines() if line.startswith("  #")) == [f"#{k}" for k in range(8)]
    _, (parent,), _ = runs(tmp_path)
    assert parent.info.status == "FAILED"
    assert os.path.exists(sweep_dir(tmp_path) / MANIFEST)
