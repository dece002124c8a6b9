"""The team set-up: a real PostgreSQL (scripts/postgres_server.py) as the backend store of a real MLflow tracking
server (scripts/tracking_server.py --backend): a parallel sweep logs to the server over HTTP, its runs and
artifacts read back through the server and lie in PostgreSQL's tables, the data outlives a restart of
PostgreSQL, and both servers stop by their PIDs."""

import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from tests.conftest import REPO
from tests.helpers import service_unavailable, team_sweep

pytestmark = pytest.mark.slow
POSTGRES = REPO / "scripts" / "postgres_server.py"
TRACKING = REPO / "scripts" / "tracking_server.py"
# MLflow's connection pool of the server's SQLAlchemy engine, as the README's team recipe sets it
POOL = {
    "MLFLOW_SQLALCHEMYSTORE_POOL_SIZE": "4",
    "MLFLOW_SQLALCHEMYSTORE_MAX_OVERFLOW": "6",
    "MLFLOW_SQLALCHEMYSTORE_POOL_RECYCLE": "1800",
}


def script(path, *args, env=None):
    return subprocess.run(
        [sys.executable, str(path), *args],
        capture_output=True,
        text=True,
        timeout=180,
        env={**os.environ, **(env or {})},
    )


def ended(pid: int) -> bool:
    """Whether process ``pid`` has exited: gone, or a zombie that init has not reaped yet (the postmaster is
    not this process's child: pg_ctl daemonizes it)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    return any(line.split()[1:2] == ["Z"] for line in status.splitlines() if line.startswith("State:"))


def runs_in_postgres(uri: str, experiment: str) -> dict[str, str]:
    """``{run id: status}`` of the experiment's runs, read from PostgreSQL's ``runs`` table directly."""
    import psycopg2

    with psycopg2.connect(uri.replace("postgresql+psycopg2://", "postgresql://")) as conn, conn.cursor() as cur:
        cur.execute(
            "SELECT r.run_uuid, r.status FROM runs r JOIN experiments e ON e.experiment_id = r.experiment_id "
            "WHERE e.name = %s",
            (experiment,),
        )
        return dict(cur.fetchall())


def start_postgres(folder: Path) -> str:
    r = script(POSTGRES, "start", "--dir", str(folder))
    if r.returncode != 0:
        # PostgreSQL's programs missing or the server not coming up: fails under CI=true, skips elsewhere
        service_unavailable("PostgreSQL", "scripts/postgres_server.py", r.stderr.strip()[-2000:])
    return r.stdout.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def team_servers():
    """PostgreSQL, and a tracking server on it; yields ``(tracking URI, its folder, PostgreSQL URI, its folder)``.
    The folders lie under /tmp: run by root, PostgreSQL runs as the ``postgres`` user, which may not enter
    pytest's temporary folders (mode 0700, root's)."""
    top = Path(tempfile.mkdtemp(prefix="tcp-team-"))
    top.chmod(0o755)
    pg_dir, srv_dir = top / "postgres", top / "mlflow"
    try:
        pg_uri = start_postgres(pg_dir)
        r = script(TRACKING, "start", "--dir", str(srv_dir), "--backend", pg_uri, env=POOL)
        assert r.returncode == 0, f"scripts/tracking_server.py start --backend {pg_uri} failed:\n{r.stdout}\n{r.stderr}"
        yield r.stdout.strip().splitlines()[-1], srv_dir, pg_uri, pg_dir
    finally:  # a no-op for what the test stopped already
        script(TRACKING, "stop", "--dir", str(srv_dir))
        script(POSTGRES, "stop", "--dir", str(pg_dir))
        shutil.rmtree(top, ignore_errors=True)  # the test's own folder (the scripts never remove the data)


def test_a_sweep_on_the_team_server_lands_in_postgresql_and_both_servers_stop_by_their_pids(
    team_servers, tcp_exe, tmp_path
):
    uri, srv_dir, pg_uri, pg_dir = team_servers
    assert pg_uri.startswith("postgresql+psycopg2://mlflow@127.0.0.1:") and pg_uri.endswith("/mlflow")
    assert (pg_dir / "postgres.uri").read_text().strip() == pg_uri
    assert script(POSTGRES, "start", "--dir", str(pg_dir)).returncode == 1  # a second start in the same folder: refused
    # the pool variables reached the server's SQLAlchemy engine (MLflow logs the options it passes)
    assert "'pool_size': 4, 'max_overflow': 6, 'pool_recycle': 1800" in (srv_dir / "server.log").read_text()

    client, runs, parents, children = team_sweep(tcp_exe, tmp_path, uri)
    local = client.download_artifacts(children[0].info.run_id, "predictions.csv", str(tmp_path))
    assert open(local).readline().startswith("repeat,fold,run,frame_id")
    # the runs lie in PostgreSQL, not in a SQLite file of the server's folder
    logged = {x.info.run_id: x.info.status for x in runs}
    assert runs_in_postgres(pg_uri, "team") == logged
    assert not list(srv_dir.glob("*.db"))

    # stop both by their PIDs: the tracking server first (it holds connections to PostgreSQL)
    srv_pid, pg_pid = int((srv_dir / "server.pid").read_text()), int((pg_dir / "postgres.pid").read_text())
    assert not ended(srv_pid) and not ended(pg_pid)
    assert script(TRACKING, "stop", "--dir", str(srv_dir)).returncode == 0
    assert ended(srv_pid)
    assert script(POSTGRES, "stop", "--dir", str(pg_dir)).returncode == 0
    assert ended(pg_pid)
    assert not (pg_dir / "postgres.pid").exists() and not (pg_dir / "postgres.uri").exists()
    assert (pg_dir / "pgdata" / "PG_VERSION").exists() and (pg_dir / "postgres.log").exists()  # its data stays
    assert script(POSTGRES, "stop", "--dir", str(pg_dir)).returncode == 1  # nothing recorded: nothing signalled

    # a restart on the same folder reuses the cluster: the sweep is still there
    again = start_postgres(pg_dir)
    try:
        assert runs_in_postgres(again, "team") == logged
    finally:
        assert script(POSTGRES, "stop", "--dir", str(pg_dir)).returncode == 0


def test_stop_signals_nothing_when_the_pid_is_not_this_postgres(tmp_path):
    other = subprocess.Popen(["sleep", "60"])
    try:
        (tmp_path / "pgdata").mkdir()
        (tmp_path / "pgdata" / "PG_VERSION").write_text("15\n")
        (tmp_path / "postgres.log").write_text("a log\n")
        (tmp_path / "postgres.pid").write_text(f"{other.pid}\n")  # a stale PID file, the number reused
        (tmp_path / "postgres.uri").write_text("postgresql+psycopg2://mlflow@127.0.0.1:1/mlflow\n")
        assert script(POSTGRES, "stop", "--dir", str(tmp_path)).returncode == 0
        assert other.poll() is None  # still running: not ours to stop
        assert not (tmp_path / "postgres.pid").exists() and not (tmp_path / "postgres.uri").exists()
        # only the files it wrote are gone: the cluster and the log stay
        assert (tmp_path / "pgdata" / "PG_VERSION").read_text() == "15\n" and (tmp_path / "postgres.log").exists()
    finally:
        other.kill()
        other.wait()


def _postgres_server_module():
    spec = importlib.util.spec_from_file_location("postgres_server", POSTGRES)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(
    ("mode", "owner", "group", "closed"),
    [
        (0o700, 0, 0, True),  # root's 0700 folder (pytest's temporary folders): closed to others
        (0o711, 0, 0, False),  # search bit for others
        (0o750, 0, 4321, False),  # the user's group may enter
        (0o700, 1234, 0, False),  # the user's own folder
        (0o070, 1234, 4321, True),  # the user's own folder without the owner's bit (the group's does not count)
    ],
)
def test_closed_ancestor_names_the_first_folder_the_servers_user_cannot_enter(
    tmp_path, monkeypatch, mode, owner, group, closed
):
    ps = _postgres_server_module()
    gate, inner = tmp_path / "gate", tmp_path / "gate" / "inner"
    inner.mkdir(parents=True)
    real_stat = Path.stat

    def stat(self, *a, **kw):  # the gate's mode and owners as given, every other folder open to all
        st = real_stat(self, *a, **kw)
        if self == gate:
            return os.stat_result((0o040000 | mode, *tuple(st)[1:4], owner, group, *tuple(st)[6:]))
        return os.stat_result((st.st_mode | 0o111, *tuple(st)[1:]))

    monkeypatch.setattr(Path, "stat", stat)
    assert ps.closed_ancestor(inner, 1234, {4321}) == (gate if closed else None)  # user 1234, group 4321
    assert ps.closed_ancestor(inner, 0, set()) is None  # root enters everything
