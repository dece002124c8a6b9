"""Start and stop a real MLflow tracking server on the loopback host, for a team set-up and for the tests.

    .venv/bin/python scripts/tracking_server.py start --dir DIR [--port PORT] [--backend URI]
    .venv/bin/python scripts/tracking_server.py stop --dir DIR

``start`` runs ``mlflow server`` on 127.0.0.1 (a free port unless ``--port``) with a SQL backend store
(``sqlite:///DIR/mlflow.db`` unless ``--backend``, e.g. a PostgreSQL URI) and ``--serve-artifacts``
(artifacts under ``DIR/artifacts``, proxied by the server: jobs need no access to the store's files), waits
until its ``/health`` answers, writes ``DIR/server.pid`` and ``DIR/server.uri``, and prints the URI. Only the
server touches the database, so many jobs can log at once. ``stop`` ends the server by the PID in
``DIR/server.pid`` (SIGTERM, then SIGKILL after 10 s) — only if that process runs ``mlflow server`` — and removes
the two files it wrote; nothing else.

MLflow's job execution (its ``huey`` consumers: eight more Python processes, each importing MLflow, for the
server-side jobs of its GenAI features) serves nothing tcp logs, so the server starts with
``MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false`` unless that variable is set: one process instead of ten, up in a
few seconds instead of half a minute on a busy 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def mlflow_exe() -> str:
    exe = Path(sys.executable).with_name("mlflow")
    return str(exe) if exe.exists() else "mlflow"


def healthy(uri: str) -> bool:
    try:
        with urllib.request.urlopen(f"{uri}/health", timeout=2) as r:
            return r.status == 200
    except OSError:
        return False


def start(folder: Path, port: int | None, backend: str | None, timeout: float = 120.0) -> str:
    """Start the server; returns its URI. Raises RuntimeError (with the server's log tail) if it does not come up."""
    folder.mkdir(parents=True, exist_ok=True)
    pid_file = folder / "server.pid"
    if pid_file.exists():
        raise RuntimeError(f"{pid_file} exists: a server started here may still run; stop it first")
    port = port or free_port()
    uri = f"http://127.0.0.1:{port}"
    log = open(folder / "server.log", "ab")
    cmd = [
        mlflow_exe(),
        "server",
        "--backend-store-uri",
        backend or f"sqlite:///{(folder / 'mlflow.db').resolve()}",
        "--serve-artifacts",
        "--artifacts-destination",
        str((folder / "artifacts").resolve()),
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--workers",
        "1",
    ]
    env = {**os.environ}
    env.setdefault("MLFLOW_SERVER_ENABLE_JOB_EXECUTION", "false")  # tcp runs no server-side jobs: no consumers
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env)
    pid_file.write_text(f"{proc.pid}\n")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            break
        if healthy(uri):
            (folder / "server.uri").write_text(uri + "\n")
            return uri
        time.sleep(0.5)
    stop(folder)
    tail = (folder / "server.log").read_text(errors="replace")[-3000:]
    raise RuntimeError(f"mlflow server did not answer on {uri} within {timeout:.0f} s:\n{tail}")


def _is_mlflow_server(pid: int) -> bool:
    """Whether process ``pid`` runs ``mlflow server`` (its command line, ``/proc/<pid>/cmdline``)."""
    try:
        args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    return any(a.endswith(b"mlflow") for a in args) and b"server" in args


def _ended(pid: int) -> bool:
    """Whether the process group ``pid`` leads has no process left (the server and its workers)."""
    try:
        os.killpg(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _wait_ended(pid: int, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if _ended(pid):
            return True
        time.sleep(0.1)
    return _ended(pid)


def stop(folder: Path) -> bool:
    """Stop the server whose PID ``folder/server.pid`` holds (its whole process group); False if none was recorded."""
    pid_file = folder / "server.pid"
    if not pid_file.exists():
        return False
    pid = int(pid_file.read_text().strip())
    if not _is_mlflow_server(pid):  # gone, or the PID now belongs to another program: signal nothing
        pid_file.unlink()
        (folder / "server.uri").unlink(missing_ok=True)
        return True
    for sig in (signal.SIGTERM, signal.SIGKILL):  # SIGKILL only if it has not ended 10 s after SIGTERM
        try:
            os.killpg(pid, sig)
        except ProcessLookupError:
            break
        if _wait_ended(pid, 10.0):
            break
    try:  # reap it when this process started it
        os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:
        pass
    pid_file.unlink()
    (folder / "server.uri").unlink(missing_ok=True)
    return True


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=("start", "stop"))
    ap.add_argument("--dir", required=True, type=Path, help="the server's folder: store, artifacts, PID, log")
    ap.add_argument("--port", type=int, default=None)
    ap.add_argument("--backend", default=None, help="backend store URI (default: sqlite in --dir)")
    args = ap.parse_args(argv)
    if args.action == "start":
        try:
            print(start(args.dir, args.port, args.backend))
        except RuntimeError as e:
            print(f"tracking_server start: {e}", file=sys.stderr)
            return 1
    elif not stop(args.dir):
        print(f"no server recorded in {args.dir / 'server.pid'}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
