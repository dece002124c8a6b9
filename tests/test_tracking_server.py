"""A real MLflow tracking server on the loopback host (scripts/tracking_server.py): a parallel sweep logs to it
over HTTP, its runs and artifacts read back through the server, and the server stops by its PID."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO
from tests.helpers import team_sweep

pytestmark = pytest.mark.slow
SCRIPT = REPO / "scripts" / "tracking_server.py"


def script(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=180)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mlflow-server")
    r = script("start", "--dir", str(folder))
    # under CI the server must come up (a failure here fails the tests, it never skips them)
    assert r.returncode == 0, f"scripts/tracking_server.py start failed:\n{r.stdout}\n{r.stderr}"
    uri = r.stdout.strip().splitlines()[-1]
    pid = int((folder / "server.pid").read_text())
    yield uri, folder, pid
    script("stop", "--dir", str(folder))


def test_a_joblib_sweep_with_tracking_server_logs_over_http_and_reads_back_with_its_artifacts(
    server, tcp_exe, tmp_path
):
    uri, folder, pid = server
    assert uri.startswith("http://127.0.0.1:")
    client, runs, parents, children = team_sweep(tcp_exe, tmp_path, uri)
    # artifacts went through the server (proxied), not to a path of this machine's choosing
    child = children[0]
    assert child.info.artifact_uri.startswith("mlflow-artifacts:")
    local = client.download_artifacts(child.info.run_id, "predictions.csv", str(tmp_path))
    assert open(local).readline().startswith("repeat,fold,run,frame_id")
    assert any((folder / "artifacts").rglob("predictions.csv"))  # stored where the server keeps them
    # tcp compare reads the sweep back through the server
    r = subprocess.run(
        [tcp_exe, "compare", parents[0].info.run_id, "--tracking-uri", uri, "--out", str(tmp_path / "cmp")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "Test RMSE, g (thesis Table 4.3)" in r.stdout and (tmp_path / "cmp" / "compare.txt").exists()
    parent_arts = {a.path for a in client.list_artifacts(parents[0].info.run_id, "compare")}
    assert "compare/compare.txt" in parent_arts  # logged under the parent, through the server


def _pgid(pid: int) -> int | None:
    try:
        return os.getpgid(pid)
    except ProcessLookupError:
        return None


def test_the_server_stops_by_its_pid(tmp_path):
    r = script("start", "--dir", str(tmp_path))
    assert r.returncode == 0, r.stderr
    pid = int((tmp_path / "server.pid").read_text())
    os.kill(pid, 0)  # running
    # the server and its uvicorn worker only: no job-execution consumers (MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false)
    group = [c for c in Path("/proc").iterdir() if c.name.isdigit() and _pgid(int(c.name)) == pid]
    commands = [(c / "cmdline").read_bytes().replace(b"\0", b" ").decode() for c in group]
    assert len(group) == 2 and not any("huey" in c for c in commands), commands
    assert script("start", "--dir", str(tmp_path)).returncode != 0  # a second start in the same folder is refused
    assert script("stop", "--dir", str(tmp_path)).returncode == 0
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    assert not (tmp_path / "server.pid").exists() and (tmp_path / "mlflow.db").exists()  # its data stays
    assert script("stop", "--dir", str(tmp_path)).returncode == 1  # nothing recorded: nothing killed


def test_stop_signals_nothing_when_the_pid_is_not_a_tracking_server(tmp_path):
    other = subprocess.Popen(["sleep", "60"])
    try:
        (tmp_path / "server.pid").write_text(f"{other.pid}\n")  # a stale PID file, the number reused
        assert script("stop", "--dir", str(tmp_path)).returncode == 0
        assert other.poll() is None  # still running: not ours to stop
        assert not (tmp_path / "server.pid").exists()
    finally:
        other.kill()
        other.wait()
