"""Cache locks where flock is missing (Lustre noflock, some NFS): the O_EXCL lock file with its owner and a
heartbeat, taken over from a dead holder; the fallback from flock; races of real processes."""

import errno
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from tcp.core import io
from tcp.core.errors import LockTimeout


@pytest.fixture
def lockfile_mode(monkeypatch):
    monkeypatch.setenv("TCP_LOCK_MODE", "lockfile")


def test_the_lock_file_names_its_owner_and_goes_with_it(lockfile_mode, tmp_path, monkeypatch):
    monkeypatch.setenv("SLURM_JOB_ID", "4242")
    entry = tmp_path / "entry"
    with io.file_lock(entry) as lock:
        owner = json.loads(lock.read_text())
        assert owner["host"] == socket.gethostname() and owner["pid"] == os.getpid() and owner["slurm_job"] == "4242"
    assert not lock.exists()


def test_a_second_holder_waits_and_times_out_naming_the_entry(lockfile_mode, tmp_path):
    entry = tmp_path / "entry"
    caught = []

    def other():
        try:
            with io.file_lock(entry, timeout=0.3):
                caught.append("acquired")
        except LockTimeout as e:
            caught.append(e)

    with io.file_lock(entry):
        with io.file_lock(entry):  # re-entrant in the holding thread
            t = threading.Thread(target=other)
            t.start()
            t.join(30)
    assert len(caught) == 1 and isinstance(caught[0], LockTimeout) and str(entry) in str(caught[0])
    with io.file_lock(entry, timeout=0.3):  # released: free again
        pass


def _write_lock(lock, host, pid, age_s=0.0):
    lock.write_text(json.dumps({"host": host, "pid": pid, "slurm_job": "", "token": "someone-else"}))
    t = time.time() - age_s
    os.utime(lock, (t, t))


def test_a_lock_of_a_dead_process_on_this_host_is_taken_over_at_once(lockfile_mode, tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    entry = tmp_path / "entry"
    _write_lock(io.lock_path(entry), socket.gethostname(), dead.pid)
    t = time.monotonic()
    with io.file_lock(entry, timeout=5) as lock:
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    assert time.monotonic() - t < 2
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # neither the old lock nor the moved copy is left


def test_a_lock_of_another_host_is_taken_over_only_when_its_heartbeat_is_stale(lockfile_mode, tmp_path, monkeypatch):
    monkeypatch.setenv("TCP_LOCK_STALE_S", "30")
    entry = tmp_path / "entry"
    lock = io.lock_path(entry)
    _write_lock(lock, "other-node", 1, age_s=5)  # fresh heartbeat: a live holder elsewhere
    with pytest.raises(LockTimeout):
        with io.file_lock(entry, timeout=0.5):
            pass
    assert json.loads(lock.read_text())["host"] == "other-node"  # left alone
    _write_lock(lock, "other-node", 1, age_s=120)  # heartbeat 2 minutes old: its job died
    with io.file_lock(entry, timeout=5) as held:
        assert json.loads(held.read_text())["host"] == socket.gethostname()


def test_the_holder_refreshes_its_heartbeat(lockfile_mode, tmp_path, monkeypatch):
    monkeypatch.setattr(io, "HEARTBEAT_S", 0.1)
    entry = tmp_path / "entry"
    with io.file_lock(entry) as lock:
        os.utime(lock, (time.time() - 100, time.time() - 100))
        time.sleep(0.5)
        assert time.time() - lock.stat().st_mtime < 5  # the heartbeat touched it again


def test_auto_falls_back_to_lock_files_where_flock_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("TCP_LOCK_MODE", raising=False)

    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, os.strerror(errno.ENOLCK))

    monkeypatch.setattr(io.fcntl, "flock", no_flock)
    entry = tmp_path / "entry"
    with io.file_lock(entry) as lock:
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    err = capsys.readouterr().err
    assert "refuses flock" in err
    # the flock probe's empty file is gone before the fallback: it does not wait STALE_S for its own probe
    assert "waiting for" not in err
    monkeypatch.setenv("TCP_LOCK_MODE", "flock")  # flock demanded: the error is not hidden
    with pytest.raises(OSError):
        with io.file_lock(entry):
            pass
    monkeypatch.setenv("TCP_LOCK_MODE", "nfs")
    with pytest.raises(ValueError, match=r"TCP_LOCK_MODE='nfs' is unknown; allowed: auto, flock, lockfile"):
        with io.file_lock(entry):
            pass


KILLED_BUILDER = """
import sys, time
from pathlib import Path
from tcp.core.io import file_lock
entry = Path(sys.argv[1])
with file_lock(entry):
    Path(sys.argv[2]).touch()  # holding the lock, building
    time.sleep(600)
"""


@pytest.mark.slow  # real processes: one killed while it builds
def test_a_builder_killed_mid_way_leaves_a_lock_the_next_job_takes_over(tmp_path):
    entry, started = tmp_path / "entry.txt", tmp_path / "started"
    env = {**os.environ, "TCP_LOCK_MODE": "lockfile"}
    p = subprocess.Popen([sys.executable, "-c", KILLED_BUILDER, str(entry), str(started)], env=env)
    deadline = time.monotonic() + 60
    while not started.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert started.exists()
    p.send_signal(signal.SIGKILL)  # SIGKILL runs no cleanup: the lock file stays
    p.wait()
    assert io.lock_path(entry).exists() and not entry.exists()
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys\nfrom pathlib import Path\nfrom tcp.core.io import file_lock, write_text_atomic\n"
            "e = Path(sys.argv[1])\nwith file_lock(e, timeout=30):\n    write_text_atomic(e, 'built')\n",
            str(entry),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert entry.read_text() == "built" and not io.lock_path(entry).exists()


@pytest.mark.slow  # 20 rounds of two real processes racing for one entry
def test_twenty_races_on_lock_files_build_each_entry_once(tmp_path):
    from tests.test_parallel import BUILD_ONCE, _two_builders

    for i in range(20):
        d = tmp_path / f"round{i}"
        d.mkdir()
        out = _two_builders(d, BUILD_ONCE, env={"TCP_LOCK_MODE": "lockfile"})
        assert len((d / "counter.txt").read_text().split()) == 1, i  # one build
        assert [o for o, _ in out] == ["first half\nsecond half\n"] * 2, i
        assert not (d / "entry.txt.lock").exists(), i
