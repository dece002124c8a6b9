"""Sweeps through submitit: tcp's launcher configs, threads sized from the allocation, the reconciliation of runs that
killed jobs left RUNNING, and real sweeps on a single-node SLURM cluster (scripts/slurm_cluster.py).

The cluster tests need a running cluster: ``.ci/run`` starts one and exports ``SLURM_CONF``. Elsewhere they skip,
naming the script (``python scripts/slurm_cluster.py start --dir DIR`` as root, then ``export SLURM_CONF=...``);
under ``CI=true`` they fail instead.
"""

import json
import os
import re
import shutil
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow import MlflowClient

from tcp.core.errors import JobRequeued
from tcp.reporting.sweepjobs import JobState, parse_sacct
from tcp.reporting.tracking.sweep import (
    PARENT_RUN_ID_TAG,
    SLURM_CANCELLED_PENDING_TAG,
    SLURM_EXIT_TAG,
    SLURM_STATE_TAG,
    reconcile_sweep,
    run_statuses,
)
from tests.conftest import REPO
from tests.helpers import compose_hydra, service_unavailable

CLUSTER_SCRIPT = "scripts/slurm_cluster.py"


# -- the launcher configs ----------------------------------------------------------------------------------------


def test_submitit_slurm_composes_to_tcps_launcher_with_tcps_defaults():
    launcher = compose_hydra("hydra/launcher=submitit_slurm").hydra.launcher
    assert launcher._target_ == "hydra_plugins.tcp_launcher.tcp_launcher.TcpSlurmLauncher"
    assert (launcher.cpus_per_task, launcher.mem_gb, launcher.timeout_min, launcher.array_parallelism) == (2, 8, 60, 16)
    assert any("OMP_NUM_THREADS=$SLURM_CPUS_PER_TASK" in line for line in launcher.setup)
    assert launcher.partition is None and launcher.max_num_timeout == 0  # the plugin's own fields, from its schema
    # tcp's: the time-limit signal's delay from the limit unless given (tcp_launcher.timeout_signal_delay)
    assert launcher.signal_delay_s is None and launcher.on_interrupt.name == "cancel"
    overridden = compose_hydra("hydra/launcher=submitit_slurm", "hydra.launcher.cpus_per_task=4").hydra.launcher
    assert overridden.cpus_per_task == 4


def test_submitit_local_composes_to_tcps_local_launcher():
    launcher = compose_hydra("hydra/launcher=submitit_local").hydra.launcher
    assert launcher._target_ == "hydra_plugins.tcp_launcher.tcp_launcher.TcpLocalLauncher"
    assert launcher.cpus_per_task == 1 and "partition" not in launcher


def test_the_launchers_compose_whichever_order_hydras_plugin_scan_takes():
    """Hydra's scan runs every plugin module again; with tcp's package first on the path it runs before
    hydra-submitit-launcher's, which then stores its entries again (config.py's docstring)."""
    code = (
        "from tests.helpers import compose_hydra; "  # not this module: it imports mlflow (seconds)
        "print(compose_hydra('hydra/launcher=submitit_slurm').hydra.launcher._target_); "
        "import hydra_plugins; print(list(hydra_plugins.__path__)[0])"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO / "src"), str(REPO)])}
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    target, first = r.stdout.strip().splitlines()[-2:]
    assert target.endswith("TcpSlurmLauncher") and first == str(REPO / "src" / "hydra_plugins")


@pytest.mark.parametrize(
    "override, key",
    [("hydra.launcher.cpus_per_taks=2", "cpus_per_taks"), ("hydra.launcher.cpus_per_task=two", "cpus_per_task")],
)
def test_a_launcher_typo_or_bad_type_is_an_error_naming_the_key(override, key):
    with pytest.raises(Exception, match=key):
        compose_hydra("hydra/launcher=submitit_slurm", override)


# -- threads from the allocation ---------------------------------------------------------------------------------


def test_allocated_cpus_reads_slurm_inside_a_job_and_tcp_job_cpus_elsewhere(monkeypatch):
    from tcp.core.parallel import allocated_cpus, available_cores

    for var in ("SLURM_JOB_ID", "SLURM_CPUS_PER_TASK", "TCP_JOB_CPUS"):
        monkeypatch.delenv(var, raising=False)
    assert allocated_cpus() is None
    monkeypatch.setenv("SLURM_CPUS_PER_TASK", "1")
    assert allocated_cpus() is None  # left over in the environment of a process that is no SLURM job
    monkeypatch.setenv("SLURM_JOB_ID", "42")
    assert allocated_cpus() == 1 and available_cores() == 1
    monkeypatch.setenv("SLURM_CPUS_PER_TASK", "")
    monkeypatch.setenv("TCP_JOB_CPUS", "3")
    assert allocated_cpus() == 3
    monkeypatch.setenv("TCP_JOB_CPUS", "0")
    assert allocated_cpus() is None


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one core: a 1-CPU allocation cannot be told from the default")
def test_a_job_caps_torch_and_blas_threads_to_its_allocation_after_numpy_is_loaded():
    code = (
        "import json, numpy, torch; from tcp.core.parallel import size_threads_to_allocation, thread_counts; "
        "before = thread_counts(); n = size_threads_to_allocation(); "
        "print(json.dumps({'before': before, 'limit': n, 'after': thread_counts()}))"
    )
    env = {
        k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    }
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**env, "SLURM_JOB_ID": "7", "SLURM_CPUS_PER_TASK": "1"},
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    got = json.loads(out.strip().splitlines()[-1])
    assert got["before"]["torch"] > 1  # the default would use more than one core here
    assert got["limit"] == 1 and got["after"] == {"torch": 1, "blas": 1}


# -- reconciliation ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def migrated_store(tmp_path_factory):
    """An empty MLflow sqlite store with its schema created (alembic's migrations: seconds), which each test's
    :func:`store` copies."""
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


def test_reconcile_fails_the_runs_of_killed_jobs_and_lists_jobs_cancelled_while_pending(store):
    uri, client, exp, parent = store
    killed, done = child(client, exp, parent, 0), child(client, exp, parent, 1, "FINISHED")
    out = reconcile_sweep(
        uri,
        parent,
        [(0, "7_0", "CANCELLED by 0"), (1, "7_1", "COMPLETED"), (2, "7_2", "CANCELLED by 0"), (3, "7_3", "COMPLETED")],
    )
    assert out == {"failed_children": [killed], "never_started": ["2:7_2:CANCELLED"], "parent": ["FAILED"]}
    assert client.get_run(killed).info.status == "FAILED"
    assert client.get_run(killed).data.tags[SLURM_STATE_TAG] == "CANCELLED"
    assert client.get_run(done).info.status == "FINISHED" and SLURM_STATE_TAG not in client.get_run(done).data.tags
    p = client.get_run(parent)
    assert p.info.status == "FAILED" and p.data.tags[SLURM_CANCELLED_PENDING_TAG] == "2:7_2:CANCELLED"


def test_reconcile_of_a_clean_sweep_changes_nothing(store):
    uri, client, exp, parent = store
    runs = [child(client, exp, parent, k, "FINISHED") for k in range(2)]
    # job 2 ran to its end without a run (tracking off in it): submitit's local executor calls that FINISHED
    assert reconcile_sweep(
        uri, parent, [(0, "9_0", "COMPLETED"), (1, "9_1", "COMPLETED"), (2, "4711", "FINISHED")]
    ) == {"failed_children": [], "never_started": [], "parent": []}
    assert client.get_run(parent).info.status == "RUNNING"  # the sweep's callback ends it
    assert [client.get_run(r).info.status for r in runs] == ["FINISHED", "FINISHED"]


def test_reconcile_a_timeout_is_recorded_with_its_state(store):
    uri, client, exp, parent = store
    run = child(client, exp, parent, 0)
    reconcile_sweep(uri, parent, [(0, "5_0", "TIMEOUT")])
    assert client.get_run(run).data.tags[SLURM_STATE_TAG] == "TIMEOUT" and client.get_run(run).info.status == "FAILED"


# -- the runs mended: a grace-period timeout, an operator's cancel, requeued attempts, a second pass ----------------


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


# -- real sweeps -------------------------------------------------------------------------------------------------


def sweep(tcp_exe, cwd, *overrides, timeout=900, env=None):
    return subprocess.run(
        [tcp_exe, "train", "-m", "data=sim_small", "progress=false", *overrides],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def runs_of(cwd):
    client = MlflowClient(f"sqlite:///{cwd}/outputs/mlflow.db")
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    parents = [r for r in runs if PARENT_RUN_ID_TAG not in r.data.tags]
    children = sorted(
        (r for r in runs if PARENT_RUN_ID_TAG in r.data.tags), key=lambda r: int(r.data.tags["tcp.job.num"])
    )
    return client, parents, children


@pytest.mark.slow
def test_a_submitit_local_sweep_lands_in_mlflow_with_one_thread_per_requested_cpu(tcp_exe, tmp_path):
    r = sweep(
        tcp_exe, tmp_path, "tnud.cd_gate=0.4,0.5", "hydra/launcher=submitit_local", "hydra.launcher.cpus_per_task=1"
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    _, parents, children = runs_of(tmp_path)
    assert len(parents) == 1 and len(children) == 2
    assert {x.info.status for x in parents + children} == {"FINISHED"}
    assert {x.data.tags[PARENT_RUN_ID_TAG] for x in children} == {parents[0].info.run_id}
    for c in children:
        assert (c.data.tags["tcp.cpus"], c.data.tags["tcp.threads.torch"]) == ("1", "1")
    # tcp sweep reads a local sweep back too: its jobs' processes have ended, their runs FINISHED; nothing to mend
    (where,) = [m.parent for m in (tmp_path / "outputs" / "multirun").glob("*/tcp_sweep.json")]
    status = subprocess.run([tcp_exe, "sweep", "status", str(where)], cwd=tmp_path, capture_output=True, text=True)
    assert status.returncode == 0, status.stderr
    assert "2 jobs: 2 FINISHED" in status.stdout  # scheduler state, then MLflow status, per job:
    assert len(re.findall(r"^#[01] +[0-9]+ +FINISHED +FINISHED ", status.stdout, re.MULTILINE)) == 2
    collect = subprocess.run([tcp_exe, "sweep", "collect", str(where)], cwd=tmp_path, capture_output=True, text=True)
    assert collect.returncode == 0 and collect.stdout.startswith("nothing to mend"), collect.stdout + collect.stderr


@pytest.fixture(scope="module")
def cluster():
    """The running cluster's environment (``SLURM_CONF`` from ``.ci/run`` or the user)."""
    return cluster_environment()


def cluster_environment() -> dict:
    """The environment of the running cluster (``SLURM_CONF`` from ``.ci/run`` or the user); skips (fails under
    ``CI=true``) without one."""
    conf = os.environ.get("SLURM_CONF")
    if not conf or not Path(conf).is_file() or shutil.which("sbatch") is None:
        service_unavailable(
            "a SLURM cluster",
            f"python {CLUSTER_SCRIPT} start --dir DIR (as root), then export SLURM_CONF",
            f"SLURM_CONF={conf!r}",
        )
    ping = subprocess.run(["scontrol", "ping"], capture_output=True, text=True, timeout=30)
    if "UP" not in ping.stdout:
        service_unavailable("the SLURM controller", CLUSTER_SCRIPT, ping.stdout.strip() + ping.stderr.strip())
    return {**os.environ, "SLURM_CONF": conf}


def sacct_states(env, job_ids):
    """The states of ``job_ids`` by ``sacct``, asked by array: tasks cancelled while pending may be reported only as
    one range line (``76_[0-1%1]``, which :func:`tcp.reporting.sweepjobs.parse_sacct` expands), which ``sacct -j
    76_1`` leaves out."""
    arrays = sorted({j.split("_")[0] for j in job_ids})
    out = subprocess.run(
        ["sacct", "-n", "-P", "-o", "JobID,State,ExitCode", "-j", ",".join(arrays)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    ).stdout
    states = parse_sacct(out)
    return {j: states[j].state for j in job_ids if j in states}


SLURM = (
    "hydra/launcher=submitit_slurm",
    "hydra.launcher.cpus_per_task=1",
    "hydra.launcher.mem_gb=2",
    "hydra.launcher.timeout_min=20",
)


@pytest.mark.slow
def test_a_four_job_sweep_through_sbatch_lands_in_mlflow_with_its_parent_and_the_requested_threads(
    cluster, tcp_exe, tmp_path
):
    r = sweep(tcp_exe, tmp_path, "tnud.cd_gate=0.3,0.4,0.5,0.6", *SLURM, env=cluster)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    _, parents, children = runs_of(tmp_path)
    assert len(parents) == 1 and len(children) == 4
    assert {x.info.status for x in parents + children} == {"FINISHED"}
    assert {x.data.tags[PARENT_RUN_ID_TAG] for x in children} == {parents[0].info.run_id}
    assert [x.data.params["tnud.cd_gate"] for x in children] == ["0.3", "0.4", "0.5", "0.6"]
    jobs = [x.data.tags["tcp.slurm.job_id"] for x in children]
    assert len({j.split("_")[0] for j in jobs}) == 1 and len(set(jobs)) == 4  # the tasks of one job array
    assert set(sacct_states(cluster, jobs).values()) == {"COMPLETED"}
    for c in children:  # one thread per requested CPU, on a node with more (task/none enforces nothing)
        tags = c.data.tags
        assert (
            tags["tcp.slurm.cpus_per_task"],
            tags["tcp.cpus"],
            tags["tcp.threads.torch"],
            tags["tcp.threads.blas"],
        ) == ("1", "1", "1", "1")


@pytest.mark.slow
def test_a_failing_job_ends_failed_with_its_parent(cluster, tcp_exe, tmp_path):
    r = sweep(tcp_exe, tmp_path, "split.folds=2,100000", *SLURM, env=cluster)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    # one summary line per failed job, with the error it raised (a config error: its message, not a traceback)
    assert "#1 " in r.stderr and "ConfigError: split.folds=100000" in r.stderr and "#0 " not in r.stderr
    _, parents, children = runs_of(tmp_path)
    assert [x.info.status for x in children] == ["FINISHED", "FAILED"]
    assert parents[0].info.status == "FAILED"


def running_child_jobs(db: Path) -> list[str]:
    """The SLURM jobs of the child runs RUNNING in the store (sorted), read with sqlite3 in read-only mode: an
    MlflowClient would migrate a database the sweep is still creating, and the two migrations collide."""
    if not db.exists():
        return []
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as con:
        rows = con.execute(
            "SELECT j.value FROM runs r JOIN tags j ON j.run_uuid = r.run_uuid AND j.key = 'tcp.slurm.job_id' "
            "JOIN tags p ON p.run_uuid = r.run_uuid AND p.key = 'mlflow.parentRunId' WHERE r.status = 'RUNNING'"
        ).fetchall()
    return sorted(r[0] for r in rows)


def running_child_job(db: Path) -> str | None:
    """The SLURM job of a child run RUNNING in the store, or None."""
    jobs = running_child_jobs(db)
    return jobs[0] if jobs else None


@pytest.mark.slow
def test_scancel_fails_the_running_jobs_run_and_the_parent_records_the_pending_job(cluster, tcp_exe, tmp_path):
    """A job cancelled while it runs runs no cleanup: the launching process closes its run FAILED (tag
    tcp.slurm_state); one cancelled while pending never started a run and is listed on the parent."""
    proc = subprocess.Popen(
        [
            tcp_exe,
            "train",
            "-m",
            "data=sim_small",
            "progress=false",
            "tnud.cd_gate=0.4,0.5",
            *SLURM,
            "hydra.launcher.array_parallelism=1",
        ],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # an empty cache: job 0 simulates its data inside its run, which gives time to cancel it
        env={**cluster, "TCP_CACHE_DIR": str(tmp_path / "cold-cache")},
    )
    try:
        deadline, job, last_error = time.monotonic() + 600, None, None
        db = tmp_path / "outputs" / "mlflow.db"
        while job is None and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.3)
            try:
                job = running_child_job(db)
            except sqlite3.Error as e:  # not created yet, or being migrated by the sweep
                last_error = e
        if job is None:
            proc.kill()
            out, err = proc.communicate()
            pytest.fail(
                f"job 0 was never seen RUNNING (sweep exit {proc.returncode}, last error {last_error!r}):\n"
                f"{out[-2000:]}\n{err[-4000:]}"
            )
        array = job.split("_")[0]
        subprocess.run(["scancel", array], env=cluster, check=True)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0, out[-2000:] + err[-2000:]
    assert "CANCELLED" in err
    client, parents, children = runs_of(tmp_path)
    assert len(children) == 1  # job 1 was still pending
    assert children[0].info.status == "FAILED" and children[0].data.tags[SLURM_STATE_TAG] == "CANCELLED"
    parent = parents[0]
    assert parent.info.status == "FAILED"
    assert parent.data.tags[SLURM_CANCELLED_PENDING_TAG] == f"1:{array}_1:CANCELLED"
    assert sacct_states(cluster, [f"{array}_0", f"{array}_1"]) == {f"{array}_0": "CANCELLED", f"{array}_1": "CANCELLED"}


@pytest.mark.slow
def test_the_cluster_script_refuses_a_second_start_and_stop_leaves_a_foreign_pid_alone(tmp_path):
    """Without starting daemons: a folder that records a cluster is refused, and a recorded PID that is not this
    cluster's daemon is never signalled."""
    other = subprocess.Popen(["sleep", "60"])
    try:
        (tmp_path / "cluster.json").write_text(json.dumps({"pids": {"slurmctld": other.pid, "munged": other.pid}}))
        if shutil.which("slurmctld") and os.geteuid() == 0:
            r = subprocess.run(
                [sys.executable, str(REPO / CLUSTER_SCRIPT), "start", "--dir", str(tmp_path)],
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert r.returncode == 1 and "cluster.json exists" in r.stderr
        r = subprocess.run(
            [sys.executable, str(REPO / CLUSTER_SCRIPT), "stop", "--dir", str(tmp_path)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 1 and "not this cluster's slurmctld" in r.stderr
        assert other.poll() is None  # still running
        assert not (tmp_path / "cluster.json").exists()
    finally:
        other.kill()
        other.wait()


@pytest.mark.slow
def test_tcp_prepare_fills_the_cache_in_slurm_jobs_and_train_then_only_reads_it(cluster, tcp_exe, tmp_path):
    small = ["data=sim_small", "+data.sim.n_runs=3", "+data.sim.frames_per_run=24", "progress=false"]
    env = {**cluster, "TCP_CACHE_DIR": str(tmp_path / "cache")}  # cold: the jobs simulate and build everything
    r = subprocess.run(
        [tcp_exe, "prepare", "--jobs", "2", *small, *SLURM],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    jobs = sorted(
        (json.loads(p.read_text()) for p in (tmp_path / "outputs" / "prepare").rglob("prepare.json")),
        key=lambda s: s["shard"],
    )
    assert [(s["shard"], s["built"]["runs"]) for s in jobs] == [(0, 2), (1, 1)]
    submitted = sorted((tmp_path / "outputs" / "prepare").rglob("*_submitted.pkl"))
    assert len(submitted) == 2  # the two shards ran as SLURM jobs (submitit's record of each)
    r = subprocess.run(
        [tcp_exe, "train", *small, "tracking=none"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900
    )
    assert r.returncode == 0, r.stderr[-3000:]
    (report,) = (tmp_path / "outputs" / "runs").rglob("report.json")
    assert json.loads(report.read_text())["cache"] == {"hits": 3, "misses": 0}
