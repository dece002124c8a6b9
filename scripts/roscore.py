"""Start and stop a ROS 1 master (``roscore``, Debian's ``ros-core``) on the loopback host, for the ROS node's
tests and for trying the node against a bag.

    python3 scripts/roscore.py start --dir DIR [--port PORT]
    python3 scripts/roscore.py stop --dir DIR

``start`` runs ``roscore -p PORT`` (a free port unless ``--port``) with ``ROS_MASTER_URI`` on 127.0.0.1,
``ROS_IP=127.0.0.1``, and ``ROS_HOME`` (``DIR/ros_home``) and ``ROS_LOG_DIR`` (``DIR/ros_home/log``) inside
DIR, so nothing is written under the user's ``~/.ros``. It waits until the master answers and knows the
``/rosout`` node (polling the master's XML-RPC API; never a fixed sleep), writes ``DIR/roscore.pid`` and
``DIR/roscore.uri``, and prints the shell lines that point a client at it (``export ROS_MASTER_URI=...``), for
``eval``. ``stop`` sends SIGINT to the PID in ``DIR/roscore.pid`` — only if that process runs ``roscore`` (its
command line) — which shuts ``rosmaster`` and ``rosout`` down with it (they run in process groups of their own),
SIGKILL after 20 s, and removes the two files it wrote; nothing else (the log folder stays, to be read).

It needs only the standard library (any Python 3: ``python3`` on PATH need not be Debian's); ``roscore`` is
found on PATH or at ``/usr/bin/roscore``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import xmlrpc.client
from pathlib import Path

PID_FILE, URI_FILE, LOG_FILE = "roscore.pid", "roscore.uri", "roscore.log"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def roscore_exe() -> str:
    exe = shutil.which("roscore") or "/usr/bin/roscore"
    if not Path(exe).exists():
        raise RuntimeError("roscore not found (PATH, /usr/bin): install Debian's ros-core (apt-get install ros-core)")
    return exe


def environment(folder: Path, uri: str) -> dict:
    """The ROS variables a client of this master needs (and roscore itself runs with)."""
    home = (folder / "ros_home").resolve()
    return {"ROS_MASTER_URI": uri, "ROS_IP": "127.0.0.1", "ROS_HOME": str(home), "ROS_LOG_DIR": str(home / "log")}


def rosout_up(uri: str) -> bool:
    """Whether the master at ``uri`` answers and has the ``/rosout`` node registered."""
    try:
        code, _, _ = xmlrpc.client.ServerProxy(uri).lookupNode("/roscore_py", "/rosout")
    except (OSError, xmlrpc.client.Error):
        return False
    return code == 1


def start(folder: Path, port: int | None, timeout: float = 60.0) -> dict:
    """Start roscore; returns its environment (:func:`environment`). Raises RuntimeError (with the log's tail) if
    it does not come up within ``timeout`` seconds."""
    folder.mkdir(parents=True, exist_ok=True)
    pid_file = folder / PID_FILE
    if pid_file.exists():
        raise RuntimeError(f"{pid_file} exists: a roscore started here may still run; stop it first")
    port = port or free_port()
    env = environment(folder, f"http://127.0.0.1:{port}")
    Path(env["ROS_LOG_DIR"]).mkdir(parents=True, exist_ok=True)
    with open(folder / LOG_FILE, "ab") as log:
        proc = subprocess.Popen(
            [roscore_exe(), "-p", str(port)],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, **env},
            start_new_session=True,
        )
    pid_file.write_text(f"{proc.pid}\n")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if rosout_up(env["ROS_MASTER_URI"]):
            (folder / URI_FILE).write_text(env["ROS_MASTER_URI"] + "\n")
            return env
        time.sleep(0.2)
    stop(folder)
    tail = (folder / LOG_FILE).read_text(errors="replace")[-3000:]
    raise RuntimeError(f"roscore did not bring up /rosout on {env['ROS_MASTER_URI']} within {timeout:.0f} s:\n{tail}")


def _is_roscore(pid: int) -> bool:
    """Whether process ``pid`` runs ``roscore`` (its command line, ``/proc/<pid>/cmdline``)."""
    try:
        args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    return any(a.endswith(b"/roscore") or a == b"roscore" for a in args[:2])


def _ended(pid: int) -> bool:
    """Whether ``pid`` has ended (gone, or a zombie waiting for its parent)."""
    try:
        os.waitpid(pid, os.WNOHANG)  # reap it when this process started it
    except ChildProcessError:
        pass
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state in ("Z", "X")


def _wait_ended(pid: int, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if _ended(pid):
            return True
        time.sleep(0.1)
    return _ended(pid)


def stop(folder: Path) -> bool:
    """Stop the roscore whose PID ``folder/roscore.pid`` holds; False if none was recorded."""
    pid_file = folder / PID_FILE
    if not pid_file.exists():
        return False
    pid = int(pid_file.read_text().strip())
    if _is_roscore(pid) and not _ended(pid):  # else gone, or the PID now belongs to another program: signal nothing
        for sig, wait in ((signal.SIGINT, 20.0), (signal.SIGKILL, 5.0)):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                break
            if _wait_ended(pid, wait):
                break
    pid_file.unlink()
    (folder / URI_FILE).unlink(missing_ok=True)
    return True


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=("start", "stop"))
    ap.add_argument("--dir", required=True, type=Path, help="roscore's folder: PID, URI, log, ROS_HOME")
    ap.add_argument("--port", type=int, default=None, help="the master's port (default: a free one)")
    args = ap.parse_args(argv)
    if args.action == "start":
        try:
            env = start(args.dir, args.port)
        except RuntimeError as e:
            print(f"roscore start: {e}", file=sys.stderr)
            return 1
        print("\n".join(f"export {k}={v}" for k, v in env.items()))
    elif not stop(args.dir):
        print(f"no roscore recorded in {args.dir / PID_FILE}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
