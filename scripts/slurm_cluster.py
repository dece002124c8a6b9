"""Start and stop a real single-node SLURM cluster on this machine, for the tests and for trying tcp's SLURM sweeps.

    python scripts/slurm_cluster.py start --dir DIR     # prints: export SLURM_CONF=DIR/slurm.conf
    python scripts/slurm_cluster.py status --dir DIR
    python scripts/slurm_cluster.py stop --dir DIR

Debian's packages (``apt-get install munge slurmctld slurmd slurmdbd slurm-client mariadb-server``), run as
root, everything on the loopback host and every piece of state under DIR:

* ``mariadbd`` (DIR/db, 127.0.0.1) holding SLURM's accounting database, and ``slurmdbd`` in front of it: submitit
  learns a job's state (RUNNING, COMPLETED, CANCELLED, TIMEOUT...) from ``sacct``, which needs accounting;
* ``munged`` with a key made for this cluster (DIR/munge), the authentication every SLURM daemon and client uses;
* ``slurmctld`` (the controller) and ``slurmd`` (one node named after this host, with its cores and 90% of its
  memory), ``proctrack/linuxproc``, ``task/none`` (no cgroups: a job's CPUs are what it asked for, not enforced).

Ports are free ones unless given. ``start`` waits until the node is idle and a job array can be accounted, writes
DIR/cluster.json (the daemons' PIDs and ports) and prints the ``export SLURM_CONF=...`` line that points SLURM's
clients (``sbatch``, ``squeue``, ``sacct``, ``scancel``, submitit) at this cluster. ``stop`` cancels the cluster's
jobs, then ends each daemon by its PID -- only a process that is that daemon and runs with this DIR -- and removes
the PID files it wrote. The databases and logs stay in DIR.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

DAEMONS = ("munged", "mariadbd", "slurmdbd", "slurmctld", "slurmd")
PACKAGES = "munge slurmctld slurmd slurmdbd slurm-client mariadb-server"
CLUSTER = "tcp"
DB_USER, DB_PASS, DB_NAME = "slurm", "slurm-local", "slurm_acct_db"


class ClusterError(RuntimeError):
    pass


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def executables() -> dict[str, str]:
    """The daemons' and clients' paths; a ClusterError naming the packages when one is missing."""
    names = (
        "munged",
        "mungekey",
        "mariadbd",
        "mariadb-install-db",
        "mariadb",
        "slurmdbd",
        "slurmctld",
        "slurmd",
        "sacctmgr",
        "sinfo",
        "scontrol",
        "scancel",
        "sbatch",
        "sacct",
    )
    found = {n: shutil.which(n) or shutil.which(n, path="/usr/sbin:/usr/bin:/sbin") for n in names}
    missing = [n for n, p in found.items() if p is None]
    if missing:
        raise ClusterError(f"missing {', '.join(missing)}: install Debian's packages: apt-get install {PACKAGES}")
    return found


def node_resources() -> tuple[int, int]:
    """(CPUs, RealMemory in MB) of this machine, the memory at 90% of MemTotal so that slurmd does not drain."""
    mem_kb = 0
    with open("/proc/meminfo") as f:
        for line in f:
            if line.startswith("MemTotal:"):
                mem_kb = int(line.split()[1])
    return os.cpu_count() or 1, int(mem_kb / 1024 * 0.9)


def slurm_conf(d: Path, host: str, ports: dict[str, int]) -> str:
    cpus, mem = node_resources()
    sock = d / "munge" / "munge.socket"
    return f"""# a single-node SLURM cluster for tcp's tests (scripts/slurm_cluster.py); state under {d}
ClusterName={CLUSTER}
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={ports["slurmctld"]}
SlurmdPort={ports["slurmd"]}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket={sock}
CredType=cred/munge
StateSaveLocation={d / "state"}
SlurmdSpoolDir={d / "spool"}
SlurmctldPidFile={d / "slurmctld.pid"}
SlurmdPidFile={d / "slurmd.pid"}
SlurmctldLogFile={d / "slurmctld.log"}
SlurmdLogFile={d / "slurmd.log"}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort={ports["slurmdbd"]}
AccountingStoragePass={sock}
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU_Memory
SchedulerType=sched/backfill
MpiDefault=none
ReturnToService=2
MinJobAge=600
KillWait=5
InactiveLimit=0
NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory={mem} State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
"""


def slurmdbd_conf(d: Path, ports: dict[str, int]) -> str:
    return f"""AuthType=auth/munge
AuthInfo=socket={d / "munge" / "munge.socket"}
DbdHost=localhost
DbdAddr=127.0.0.1
DbdPort={ports["slurmdbd"]}
SlurmUser=root
PidFile={d / "slurmdbd.pid"}
LogFile={d / "slurmdbd.log"}
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort={ports["mariadb"]}
StorageUser={DB_USER}
StoragePass={DB_PASS}
StorageLoc={DB_NAME}
"""


def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no log)"


def _wait(what: str, check, timeout: float, log: Path | None = None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if check():
            return
        time.sleep(0.5)
    raise ClusterError(f"{what} did not come up within {timeout:.0f} s" + (f"; {log}:\n{_tail(log)}" if log else ""))


def _ok(cmd: list[str], env: dict | None = None, timeout: float = 30) -> bool:
    try:
        return subprocess.run(cmd, capture_output=True, timeout=timeout, env=env).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def _run(cmd: list[str], what: str, env: dict | None = None, timeout: float = 120) -> str:
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    if r.returncode != 0:
        raise ClusterError(f"{what} failed ({' '.join(cmd)}):\n{r.stdout[-2000:]}{r.stderr[-2000:]}")
    return r.stdout


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(1)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _read_pid(path: Path) -> int | None:
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def start(d: Path, timeout: float = 180.0) -> str:
    """Start the cluster in ``d``; returns the path of its slurm.conf. Stops what it started if a piece fails."""
    exe = executables()
    if os.geteuid() != 0:
        raise ClusterError("the local cluster runs its daemons as root (SlurmUser=root): run this as root")
    d = d.resolve()
    if (d / "cluster.json").exists():
        raise ClusterError(f"{d / 'cluster.json'} exists: a cluster started here may still run; stop it first")
    for sub in ("state", "spool", "munge", "db"):
        (d / sub).mkdir(parents=True, exist_ok=True)
    os.chmod(d / "munge", 0o700)
    host = socket.gethostname().split(".")[0]
    ports = {k: free_port() for k in ("mariadb", "slurmdbd", "slurmctld", "slurmd")}
    conf = d / "slurm.conf"
    conf.write_text(slurm_conf(d, host, ports))
    dbd_conf = d / "slurmdbd.conf"
    dbd_conf.write_text(slurmdbd_conf(d, ports))
    os.chmod(dbd_conf, 0o600)  # slurmdbd refuses a readable file: it holds the database password
    env = {**os.environ, "SLURM_CONF": str(conf)}
    state = {"dir": str(d), "slurm_conf": str(conf), "ports": ports, "pids": {}}
    try:
        _start_munge(d, exe)
        state["pids"]["munged"] = _read_pid(d / "munge" / "munged.pid")
        state["pids"]["mariadbd"] = _start_mariadb(d, exe, ports["mariadb"], timeout)
        _write_state(d, state)  # from here on `stop` can end what runs
        subprocess.Popen([exe["slurmdbd"]], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).wait(30)
        _wait("slurmdbd", lambda: _port_open(ports["slurmdbd"]), timeout, d / "slurmdbd.log")
        state["pids"]["slurmdbd"] = _read_pid(d / "slurmdbd.pid")
        _write_state(d, state)
        _wait(
            "the accounting database",
            lambda: (
                _ok([exe["sacctmgr"], "-i", "add", "cluster", CLUSTER], env)
                or CLUSTER in _run([exe["sacctmgr"], "-n", "-P", "list", "cluster", "format=cluster"], "sacctmgr", env)
            ),
            timeout,
            d / "slurmdbd.log",
        )
        _run([exe["slurmctld"], "-f", str(conf)], "slurmctld", env)
        _wait(
            "slurmctld",
            lambda: (
                _ok([exe["scontrol"], "ping"], env) and "UP" in _run([exe["scontrol"], "ping"], "scontrol ping", env)
            ),
            timeout,
            d / "slurmctld.log",
        )
        state["pids"]["slurmctld"] = _read_pid(d / "slurmctld.pid")
        _write_state(d, state)
        _run([exe["slurmd"], "-f", str(conf), "-N", host], "slurmd", env)
        _wait("slurmd", lambda: (d / "slurmd.pid").exists(), timeout, d / "slurmd.log")
        state["pids"]["slurmd"] = _read_pid(d / "slurmd.pid")
        _write_state(d, state)
        _wait(
            "the node",
            lambda: _run([exe["sinfo"], "-h", "-N", "-o", "%T"], "sinfo", env).strip() in ("idle", "mixed"),
            timeout,
            d / "slurmd.log",
        )
    except BaseException:
        stop(d, quiet=True)
        raise
    return str(conf)


def _start_munge(d: Path, exe: dict) -> None:
    key = d / "munge" / "munge.key"
    if not key.exists():
        _run([exe["mungekey"], "-c", "-k", str(key), "-b", "1024"], "mungekey")
        os.chmod(key, 0o400)
    sock = d / "munge" / "munge.socket"
    _run(
        [
            exe["munged"],
            "--force",
            f"--key-file={key}",
            f"--socket={sock}",
            f"--pid-file={d / 'munge' / 'munged.pid'}",
            f"--log-file={d / 'munge' / 'munged.log'}",
            f"--seed-file={d / 'munge' / 'seed'}",
        ],
        "munged",
    )
    munge = shutil.which("munge") or "munge"
    _wait(
        "munged", lambda: _ok(["sh", "-c", f"{munge} -n -S {sock} | unmunge -S {sock}"]), 30, d / "munge" / "munged.log"
    )


def _start_mariadb(d: Path, exe: dict, port: int, timeout: float) -> int:
    db = d / "db"
    if not (db / "mysql").exists():
        _run(
            [
                exe["mariadb-install-db"],
                "--no-defaults",
                f"--datadir={db}",
                "--user=root",
                "--auth-root-authentication-method=normal",
                "--skip-test-db",
            ],
            "mariadb-install-db",
            timeout=300,
        )
    sock = d / "mysql.sock"
    log = open(d / "mariadb.log", "ab")
    proc = subprocess.Popen(
        [
            exe["mariadbd"],
            "--no-defaults",
            f"--datadir={db}",
            "--user=root",
            "--bind-address=127.0.0.1",
            f"--port={port}",
            f"--socket={sock}",
            f"--pid-file={d / 'mariadb.pid'}",
            "--skip-name-resolve",
            "--innodb-buffer-pool-size=128M",
            "--innodb-lock-wait-timeout=900",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    _wait("mariadbd", lambda: _port_open(port) or proc.poll() is not None, timeout, d / "mariadb.log")
    if proc.poll() is not None:
        raise ClusterError(f"mariadbd exited ({proc.returncode}); {d / 'mariadb.log'}:\n{_tail(d / 'mariadb.log')}")
    sql = (
        f"CREATE USER IF NOT EXISTS '{DB_USER}'@'127.0.0.1' IDENTIFIED BY '{DB_PASS}'; "
        f"GRANT ALL ON {DB_NAME}.* TO '{DB_USER}'@'127.0.0.1'; FLUSH PRIVILEGES;"
    )
    _run(
        [exe["mariadb"], "--no-defaults", f"--socket={sock}", "-u", "root", "-e", sql], "creating SLURM's database user"
    )
    return proc.pid


def _write_state(d: Path, state: dict) -> None:
    tmp = d / f".cluster.json.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(state, indent=1))
    os.replace(tmp, d / "cluster.json")


def _is_ours(pid: int, daemon: str, d: Path) -> bool:
    """True if ``pid`` runs ``daemon`` with this cluster's folder in its command line or its SLURM_CONF."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    except OSError:
        return False
    if not argv or Path(argv[0].decode(errors="replace")).name != daemon:
        return False
    needle = str(d).encode()
    return any(needle in a for a in argv) or f"SLURM_CONF={d / 'slurm.conf'}".encode() in environ


def _end(pid: int, grace: float = 20.0) -> None:
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + grace
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        if Path(f"/proc/{pid}/stat").exists() and Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z":
            return  # a zombie: ended, waiting for its parent
        time.sleep(0.2)
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def stop(d: Path, quiet: bool = False) -> int:
    """Cancel the cluster's jobs and end its daemons (slurmd first, munged last); returns how many were ended."""
    d = d.resolve()
    try:
        state = json.loads((d / "cluster.json").read_text())
    except (OSError, ValueError):
        state = {"pids": {}}
    pids = dict(state.get("pids") or {})
    for daemon, pid_file in (
        ("slurmd", d / "slurmd.pid"),
        ("slurmctld", d / "slurmctld.pid"),
        ("slurmdbd", d / "slurmdbd.pid"),
        ("mariadbd", d / "mariadb.pid"),
        ("munged", d / "munge" / "munged.pid"),
    ):
        pids.setdefault(daemon, _read_pid(pid_file))
    env = {**os.environ, "SLURM_CONF": str(d / "slurm.conf")}
    if pids.get("slurmctld") and _is_ours(int(pids["slurmctld"]), "slurmctld", d) and shutil.which("scancel"):
        _ok(["scancel", "--full", "--cluster", CLUSTER, "--user", "root"], env)
        _ok(["scancel", "--user", "root"], env)
        time.sleep(1)
    ended = 0
    for daemon in reversed(DAEMONS):  # slurmd, slurmctld, slurmdbd, mariadbd, munged
        pid = pids.get(daemon)
        if pid and _is_ours(int(pid), daemon, d):
            _end(int(pid))
            ended += 1
        elif pid and not quiet:
            print(f"{daemon}: PID {pid} is not this cluster's {daemon}: left alone", file=sys.stderr)
    for f in (
        d / "slurmd.pid",
        d / "slurmctld.pid",
        d / "slurmdbd.pid",
        d / "mariadb.pid",
        d / "munge" / "munged.pid",
        d / "cluster.json",
    ):
        f.unlink(missing_ok=True)
    return ended


def status(d: Path) -> dict[str, bool]:
    d = d.resolve()
    try:
        pids = json.loads((d / "cluster.json").read_text()).get("pids") or {}
    except (OSError, ValueError):
        pids = {}
    return {daemon: bool(pids.get(daemon)) and _is_ours(int(pids[daemon]), daemon, d) for daemon in DAEMONS}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=["start", "stop", "status"])
    ap.add_argument("--dir", required=True, type=Path, help="the cluster's folder (configs, state, logs)")
    ap.add_argument("--timeout", type=float, default=180.0, help="seconds each daemon may take to come up")
    args = ap.parse_args(argv)
    if args.action == "start":
        try:
            t0 = time.monotonic()
            conf = start(args.dir, args.timeout)
        except ClusterError as e:
            print(f"slurm_cluster: {e}", file=sys.stderr)
            return 1
        print(f"slurm_cluster: up in {time.monotonic() - t0:.0f} s", file=sys.stderr)
        print(f"export SLURM_CONF={conf}")
        return 0
    if args.action == "stop":
        n = stop(args.dir)
        print(f"slurm_cluster: ended {n} daemons", file=sys.stderr)
        return 0 if n else 1
    up = status(args.dir)
    for daemon, running in up.items():
        print(f"{daemon}: {'running' if running else 'not running'}")
    return 0 if all(up.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
