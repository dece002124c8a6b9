"""Start and stop a PostgreSQL server on the loopback host, the backend store of a team's MLflow tracking server.

    .venv/bin/python scripts/postgres_server.py start --dir DIR [--port PORT] [--bindir BIN] [--user NAME]
    .venv/bin/python scripts/postgres_server.py stop --dir DIR

``start`` runs Debian's PostgreSQL (``/usr/lib/postgresql/<major>/bin``, the newest there, unless ``--bindir``) on
127.0.0.1 only (a free port unless ``--port``), with all its state inside DIR: the cluster in ``DIR/pgdata``
(``initdb`` on the first start; a later start reuses it), its Unix socket in ``DIR/socket``, its log in
``DIR/postgres.log``. It waits until the server accepts connections, creates the role and database ``mlflow``
if they are missing, writes ``DIR/postgres.pid`` and ``DIR/postgres.uri`` (the SQLAlchemy URI
``postgresql+psycopg2://mlflow@127.0.0.1:PORT/mlflow``, for ``tracking_server.py start --backend``) and prints
the URI. Connections from the loopback host need no password (``trust``): the server is as open as the
tracking server in front of it, to the users of this machine only.

PostgreSQL refuses to run as root: run by root, the script runs the server as ``--user`` (default ``postgres``,
the system user that Debian's package creates) and gives DIR to that user; every folder above DIR must let it
pass (``/tmp/...`` does; a 0700 home or pytest's temporary folders do not).

``stop`` ends the server by the PID in ``DIR/postgres.pid`` (SIGINT, PostgreSQL's fast shutdown; SIGQUIT after
60 s) — only if that process runs a ``postgres`` binary in ``DIR/pgdata`` — and removes the two files it wrote.
The cluster and its log stay. The script installs nothing.
"""

from __future__ import annotations

import argparse
import os
import pwd
import re
import shlex
import signal
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

ROLE = DATABASE = "mlflow"
SUPERUSER = "postgres"
# Create the role and the database once: a restart on the same DIR finds them (psql's \gexec runs each row).
BOOTSTRAP_SQL = f"""\
SELECT 'CREATE ROLE {ROLE} LOGIN' WHERE NOT EXISTS (SELECT FROM pg_roles WHERE rolname = '{ROLE}')\\gexec
SELECT 'CREATE DATABASE {DATABASE} OWNER {ROLE}'
    WHERE NOT EXISTS (SELECT FROM pg_database WHERE datname = '{DATABASE}')\\gexec
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def find_bindir(bindir: Path | None = None) -> Path:
    """The folder of PostgreSQL's server programs (``initdb``, ``pg_ctl``, ``postgres``, ``psql``): ``bindir`` if
    given, else Debian's ``/usr/lib/postgresql/<major>/bin`` of the newest major, else the folder of ``postgres``
    on ``PATH``. Raises RuntimeError naming what is missing."""
    need = ("initdb", "pg_ctl", "postgres", "psql")
    if bindir is None:
        debian = sorted(
            Path("/usr/lib/postgresql").glob("*/bin/postgres"),
            key=lambda p: int(p.parts[-3]) if p.parts[-3].isdigit() else -1,
        )
        if debian:
            bindir = debian[-1].parent
        else:
            found = [Path(d) / "postgres" for d in os.environ.get("PATH", "").split(os.pathsep)]
            bindir = next((p.parent for p in found if p.is_file() and os.access(p, os.X_OK)), None)
    if bindir is None:
        raise RuntimeError(
            "no PostgreSQL server programs in /usr/lib/postgresql/*/bin or on PATH: install Debian's "
            "postgresql package (apt-get install postgresql), or pass --bindir"
        )
    missing = [n for n in need if not os.access(bindir / n, os.X_OK)]
    if missing:
        raise RuntimeError(f"{bindir} lacks {', '.join(missing)}: expected PostgreSQL's {', '.join(need)}")
    return bindir


def closed_ancestor(folder: Path, uid: int, gids: set[int]) -> Path | None:
    """The first folder of ``folder``'s path (from ``/`` down, ``folder`` itself included) that the user
    ``uid`` (groups ``gids``) may not enter (no search bit for it), or None if it can reach ``folder``."""
    for d in [*reversed(folder.parents), folder]:
        st = d.stat()
        if uid == 0:
            continue
        if st.st_uid == uid:
            ok = st.st_mode & stat.S_IXUSR
        elif st.st_gid in gids:
            ok = st.st_mode & stat.S_IXGRP
        else:
            ok = st.st_mode & stat.S_IXOTH
        if not ok:
            return d
    return None


class Runner:
    """Runs PostgreSQL's programs as the unprivileged user the server runs as (this process's user unless root)."""

    def __init__(self, user: str | None):
        if os.geteuid() != 0:
            me = pwd.getpwuid(os.geteuid()).pw_name
            if user not in (None, me):
                raise RuntimeError(f"--user {user}: only root can run the server as another user (this is {me})")
            self.pw = None
            return
        name = user or SUPERUSER
        try:
            self.pw = pwd.getpwnam(name)
        except KeyError:
            raise RuntimeError(
                f"run as root, PostgreSQL needs an unprivileged user, and there is no user {name!r} "
                "(Debian's postgresql package creates 'postgres'); pass --user NAME"
            ) from None
        if self.pw.pw_uid == 0:
            raise RuntimeError(f"--user {name}: PostgreSQL refuses to run as root (uid 0); name an unprivileged user")

    @property
    def uid(self) -> int:
        return self.pw.pw_uid if self.pw else os.geteuid()

    def groups(self) -> set[int]:
        if self.pw is None:
            return set(os.getgroups()) | {os.getegid()}
        return set(os.getgrouplist(self.pw.pw_name, self.pw.pw_gid))

    def own(self, path: Path) -> None:
        """Give ``path`` (a folder or file this script made or was given as DIR) to the server's user."""
        if self.pw is not None:
            os.chown(path, self.pw.pw_uid, self.pw.pw_gid)

    def run(self, cmd: list[str], cwd: Path, timeout: float, **kw) -> subprocess.CompletedProcess:
        """Run ``cmd`` as the server's user; RuntimeError if it outlasts ``timeout`` seconds."""
        if self.pw is not None:
            kw.update(
                env={**os.environ, "HOME": self.pw.pw_dir, "USER": self.pw.pw_name, "LOGNAME": self.pw.pw_name},
                user=self.pw.pw_uid,
                group=self.pw.pw_gid,
                extra_groups=sorted(self.groups()),
            )
        try:
            return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, **kw)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"{Path(cmd[0]).name} did not finish within {timeout:.0f} s") from None


def _tail(path: Path, n: int = 3000) -> str:
    try:
        return path.read_text(errors="replace")[-n:]
    except OSError:
        return ""


def start(
    folder: Path, port: int | None = None, bindir: Path | None = None, user: str | None = None, timeout: float = 120.0
) -> str:
    """Start the server; returns its SQLAlchemy URI. Raises RuntimeError (with the log's tail) if it does not
    come up, and then stops what it started."""
    folder = folder.resolve()
    bindir = find_bindir(bindir)
    runner = Runner(user)
    pid_file = folder / "postgres.pid"
    if pid_file.exists():
        raise RuntimeError(f"{pid_file} exists: a server started here may still run; stop it first")
    pgdata, sockets, log = folder / "pgdata", folder / "socket", folder / "postgres.log"
    port = port or free_port()
    if len(os.fsencode(sockets / f".s.PGSQL.{port}")) >= 108:  # sun_path of a Unix socket, NUL included
        raise RuntimeError(
            f"{folder} is too long a path for PostgreSQL's Unix socket in it ({sockets}): choose a shorter --dir"
        )
    # DIR itself is given to the server's user; what lies above it (what exists of it) must let that user pass
    above = next(p for p in folder.parents if p.exists()) if not folder.exists() else folder.parent
    closed = closed_ancestor(above, runner.uid, runner.groups())
    if closed is not None:
        raise RuntimeError(
            f"the server's user (uid {runner.uid}) cannot enter {closed}, so not {folder}: "
            "choose a folder it can reach (e.g. under /tmp or /srv)"
        )
    folder.mkdir(parents=True, exist_ok=True)
    runner.own(folder)
    if not (pgdata / "PG_VERSION").exists():
        r = runner.run(
            [str(bindir / "initdb"), "-D", str(pgdata), "-U", SUPERUSER, "--auth=trust", "-E", "UTF8", "--no-locale"],
            cwd=folder,
            timeout=timeout,
        )
        if r.returncode != 0:
            raise RuntimeError(f"initdb {pgdata} failed:\n{(r.stdout + r.stderr)[-3000:]}")
    sockets.mkdir(mode=0o700, exist_ok=True)
    runner.own(sockets)
    options = " ".join(["-c", "listen_addresses=127.0.0.1", "-p", str(port), "-k", shlex.quote(str(sockets))])
    try:  # -w: pg_ctl returns once the server accepts connections
        r = runner.run(
            [
                str(bindir / "pg_ctl"),
                "start",
                "-w",
                "-t",
                str(int(timeout)),
                "-D",
                str(pgdata),
                "-l",
                str(log),
                "-o",
                options,
            ],
            cwd=folder,
            timeout=timeout + 30,
        )
        said = (r.stdout + r.stderr)[-1000:] if r.returncode != 0 else ""
    except RuntimeError as e:
        said = str(e)
    pid = _postmaster_pid(pgdata)
    if pid is not None and _is_this_postgres(pid, pgdata):
        pid_file.write_text(f"{pid}\n")
    if said or not pid_file.exists():
        stop(folder)
        raise RuntimeError(f"PostgreSQL did not start on 127.0.0.1:{port}:\n{said}\n{_tail(log)}")
    r = runner.run(
        [
            str(bindir / "psql"),
            "-h",
            "127.0.0.1",
            "-p",
            str(port),
            "-U",
            SUPERUSER,
            "-d",
            "postgres",
            "-v",
            "ON_ERROR_STOP=1",
            "-qAt",
            "-f",
            "-",
        ],
        cwd=folder,
        input=BOOTSTRAP_SQL,
        timeout=timeout,
    )
    if r.returncode != 0:
        stop(folder)
        raise RuntimeError(
            f"PostgreSQL on 127.0.0.1:{port} started, but creating the role and database "
            f"{DATABASE!r} failed:\n{(r.stdout + r.stderr)[-3000:]}"
        )
    uri = f"postgresql+psycopg2://{ROLE}@127.0.0.1:{port}/{DATABASE}"
    (folder / "postgres.uri").write_text(uri + "\n")
    return uri


def _postmaster_pid(pgdata: Path) -> int | None:
    """The PID on the first line of PostgreSQL's own ``pgdata/postmaster.pid``, or None."""
    try:
        first = (pgdata / "postmaster.pid").read_text().splitlines()[0]
    except (OSError, IndexError):
        return None
    return int(first) if re.fullmatch(r"\d+", first.strip()) else None


def _is_this_postgres(pid: int, pgdata: Path) -> bool:
    """Whether process ``pid`` runs a ``postgres`` binary whose working folder is ``pgdata`` (the postmaster
    changes into its data folder): a PID reused by another program, or another cluster's server, is not."""
    try:
        exe = os.readlink(f"/proc/{pid}/exe")
        cwd = os.readlink(f"/proc/{pid}/cwd")
    except OSError:  # gone, a zombie, or not ours to inspect
        return False
    return Path(exe).name == "postgres" and Path(cwd) == pgdata.resolve()


def _wait_gone(pid: int, pgdata: Path, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not _is_this_postgres(pid, pgdata):
            return True
        time.sleep(0.1)
    return not _is_this_postgres(pid, pgdata)


def stop(folder: Path) -> bool:
    """Stop the server whose PID ``folder/postgres.pid`` holds; False if none was recorded."""
    folder = folder.resolve()
    pid_file, pgdata = folder / "postgres.pid", folder / "pgdata"
    if not pid_file.exists():
        return False
    text = pid_file.read_text().strip()
    pid = int(text) if text.isdigit() else None
    if pid is not None and _is_this_postgres(pid, pgdata):  # else gone, or the PID is another program's: signal nothing
        for sig, seconds in ((signal.SIGINT, 60.0), (signal.SIGQUIT, 10.0), (signal.SIGKILL, 10.0)):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                break
            if _wait_gone(pid, pgdata, seconds):
                break
    pid_file.unlink()
    (folder / "postgres.uri").unlink(missing_ok=True)
    return True


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=("start", "stop"))
    ap.add_argument("--dir", required=True, type=Path, help="the server's folder: cluster, socket, log, PID, URI")
    ap.add_argument("--port", type=int, default=None)
    ap.add_argument("--bindir", type=Path, default=None, help="PostgreSQL's programs (default: Debian's, newest)")
    ap.add_argument("--user", default=None, help="run by root: the unprivileged user to run it as (default: postgres)")
    args = ap.parse_args(argv)
    if args.action == "start":
        try:
            print(start(args.dir, args.port, args.bindir, args.user))
        except RuntimeError as e:
            print(f"postgres_server start: {e}", file=sys.stderr)
            return 1
    elif not stop(args.dir):
        print(f"no server recorded in {args.dir / 'postgres.pid'}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
