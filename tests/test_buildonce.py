"""The one build-once helper every cache uses (tcp.core.buildonce, issue 26 item 3; issue 27 item 5): built
once by concurrent builders, a lock of a killed builder taken over, nothing left by a failed build, a damaged
entry reported, removed and rebuilt."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import warnings

import pytest

from tcp.core import io
from tcp.core.buildonce import DIR_MANIFEST, FILE_MANIFEST_SUFFIX, CacheEntry, DamagedEntry, build_once

LOCK_MODES = ["flock", "lockfile"]


@pytest.fixture(params=LOCK_MODES)
def lock_mode(request, monkeypatch):
    monkeypatch.setenv("TCP_LOCK_MODE", request.param)
    return request.param


def write_file(text):
    """A ``build`` writing ``text`` to a file entry, counting its calls in ``calls``."""
    calls = []

    def build(tmp):
        calls.append(tmp)
        tmp.write_text(text)
        return text

    return build, calls


def write_folder(files):
    calls = []

    def build(tmp):
        calls.append(tmp)
        for rel, text in files.items():
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            (tmp / rel).write_text(text)
        return sorted(files)

    return build, calls


def read_text(path):
    return path.read_text()


def read_folder(path):
    return sorted(str(p.relative_to(path)) for p in path.rglob("*") if p.is_file() and p.name != DIR_MANIFEST)


def listing(d):
    return sorted(p.name for p in d.iterdir())


# ---- building and reading ----------------------------------------------------------------------------


def test_a_file_entry_is_built_once_with_its_manifest_then_read(tmp_path, lock_mode):
    entry = tmp_path / "a.txt"
    build, calls = write_file("hello")
    assert build_once(entry, build, read_text) == ("hello", False)
    assert build_once(entry, build, read_text) == ("hello", True)
    assert len(calls) == 1 and calls[0].name.startswith(".a.txt.") and calls[0].name.endswith(".partial")
    assert listing(tmp_path) == ["a.txt", "a.txt" + FILE_MANIFEST_SUFFIX]  # no lock, no temporary left
    doc = json.loads((tmp_path / ("a.txt" + FILE_MANIFEST_SUFFIX)).read_text())
    assert doc["files"]["a.txt"]["size"] == 5 and len(doc["files"]["a.txt"]["sha256"]) == 64


def test_a_folder_entry_carries_its_manifest_inside(tmp_path, lock_mode):
    entry = tmp_path / "key"
    build, calls = write_folder({"run/a.txt": "a", "COMPLETE": "ok"})
    assert build_once(entry, build, read_folder, check="size") == (["COMPLETE", "run/a.txt"], False)
    assert build_once(entry, build, read_folder, check="size") == (["COMPLETE", "run/a.txt"], True)
    assert len(calls) == 1 and listing(tmp_path) == ["key"]
    doc = json.loads((entry / DIR_MANIFEST).read_text())
    assert sorted(doc["files"]) == ["COMPLETE", "run/a.txt"]


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_a_build_that_raises_leaves_neither_entry_nor_temporary(tmp_path, lock_mode, kind):
    entry = tmp_path / "entry"
    seen = []

    def build(tmp):
        if kind == "file":
            tmp.write_text("half")
        else:
            (tmp / "sub").mkdir(parents=True)
            (tmp / "sub" / "x").write_text("half")
        seen.append(tmp.exists())
        raise RuntimeError("build failed")

    with pytest.raises(RuntimeError, match="build failed"):
        build_once(entry, build, read_text)
    assert seen == [True] and listing(tmp_path) == []

    def interrupted(tmp):
        tmp.write_text("x")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):  # an interrupt too
        build_once(entry, interrupted, read_text)
    assert listing(tmp_path) == []
    assert build_once(entry, write_file("whole")[0], read_text) == ("whole", False)


def test_a_build_that_writes_nothing_is_an_error_naming_the_entry(tmp_path):
    with pytest.raises(FileNotFoundError, match=re.escape(str(tmp_path / "e"))):
        build_once(tmp_path / "e", lambda tmp: None, read_text, what="test entry")
    assert listing(tmp_path) == []


def test_an_unknown_check_is_refused():
    with pytest.raises(ValueError, match=r"check='md5' is unknown; allowed: 'sha256', 'size', None"):
        CacheEntry("x", check="md5")


# ---- damaged entries: reported, removed, rebuilt -----------------------------------------------------


def _rebuilt(entry, build, read, match, **options):
    with pytest.warns(UserWarning, match=match) as caught:
        value, hit = build_once(entry, build, read, **options)
    (w,) = [w for w in caught if issubclass(w.category, UserWarning)]
    assert str(entry) in str(w.message) and "removing and rebuilding it" in str(w.message), str(w.message)
    assert not hit
    return value


@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda p: p.write_text("hel"), r"a\.txt has 3 bytes, its manifest says 5"),
        (lambda p: p.write_text("jello"), r"the SHA-256 of a\.txt is not the one its manifest records"),
        (
            lambda p: p.with_name(p.name + FILE_MANIFEST_SUFFIX).write_text("{not json"),
            r"its manifest a\.txt\.manifest\.json is unreadable",
        ),
    ],
    ids=["truncated", "altered", "manifest"],
)
def test_a_damaged_file_entry_is_reported_removed_and_rebuilt(tmp_path, damage, match):
    entry = tmp_path / "a.txt"
    build, calls = write_file("hello")
    build_once(entry, build, read_text)
    damage(entry)
    assert _rebuilt(entry, build, read_text, match) == "hello" and len(calls) == 2
    assert entry.read_text() == "hello"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert build_once(entry, build, read_text) == ("hello", True)
    assert listing(tmp_path) == ["a.txt", "a.txt" + FILE_MANIFEST_SUFFIX]


@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda d: (d / "run" / "a.txt").write_text(""), r"run/a\.txt has 0 bytes, its manifest says 4"),
        (lambda d: (d / "run" / "a.txt").unlink(), r"run/a\.txt is missing"),
        (lambda d: (d / DIR_MANIFEST).unlink(), r"it has no manifest .*, and no COMPLETE"),
    ],
    ids=["truncated", "removed", "no-manifest-unreadable"],
)
def test_a_damaged_folder_entry_is_reported_removed_and_rebuilt(tmp_path, damage, match):
    def read(path):
        if not (path / "COMPLETE").is_file():
            raise DamagedEntry("no COMPLETE marker")
        return read_folder(path)

    entry = tmp_path / "key"
    build, calls = write_folder({"run/a.txt": "aaaa", "COMPLETE": "ok"})
    build_once(entry, build, read, check="size")
    if "COMPLETE" in match:
        (entry / "COMPLETE").unlink()
    damage(entry)
    assert _rebuilt(entry, build, read, match, check="size") == ["COMPLETE", "run/a.txt"] and len(calls) == 2
    assert (entry / "run" / "a.txt").read_text() == "aaaa" and listing(tmp_path) == ["key"]


def test_an_entry_its_reader_refuses_is_rebuilt_with_the_caches_own_words(tmp_path):
    entry = tmp_path / "fit.npz"
    entry.write_text("garbage")

    def read(path):
        if path.read_text() != "fitted":
            raise DamagedEntry("not a fit")
        return "fitted"

    with pytest.warns(
        UserWarning, match=rf"^fit cache entry {re.escape(str(entry))} is unreadable \(not a fit\); refitting$"
    ):
        value, hit = build_once(
            entry,
            write_file("fitted")[0],
            read,
            check=None,
            what="fit cache entry",
            damaged="unreadable",
            then="refitting",
        )
    assert (value, hit) == ("fitted", False) and listing(tmp_path) == ["fit.npz"]  # check=None: no manifest


def test_an_entry_without_a_manifest_is_adopted_when_it_reads_whole(tmp_path):
    entry = tmp_path / "old.txt"
    entry.write_text("written by an older tcp")  # complete (renamed into place) but without a manifest
    build, calls = write_file("new")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert build_once(entry, build, read_text) == ("written by an older tcp", True)
    assert calls == [] and (tmp_path / ("old.txt" + FILE_MANIFEST_SUFFIX)).is_file()
    entry.write_text("written by an older tcq")  # from now on it is verified
    assert _rebuilt(entry, build, read_text, "SHA-256") == "new"


def test_private_names_of_dead_builders_and_legacy_leftovers_go_before_a_build(tmp_path):
    entry = tmp_path / "key"
    dead = tmp_path / f".key.{999999}-0123abcd.partial"
    (dead / "images").mkdir(parents=True)
    other = tmp_path / f".key.b.{999999}-0123abcd.partial"  # another entry's (key.b): not this one's to remove
    other.write_text("x")
    legacy = tmp_path / "key.building"
    legacy.mkdir()
    build_once(entry, write_folder({"a": "a"})[0], read_folder, check="size", leftovers=[legacy])
    assert listing(tmp_path) == [other.name, "key"]


# ---- processes -------------------------------------------------------------------------------------------

BUILDER = """
import os, sys, time
from pathlib import Path
from tcp.core.buildonce import build_once

entry, counter, go = map(Path, sys.argv[1:4])
(go.parent / f"ready-{os.getpid()}").touch()
while not go.exists():  # start both builders at the same moment
    time.sleep(0.01)

def build(tmp):
    with open(counter, "a") as f:
        f.write(f"{os.getpid()}\\n")
    tmp.write_text("first half\\n")
    time.sleep(1.0)  # a reader now would find no entry, never half of one
    with open(tmp, "a") as f:
        f.write("second half\\n")
    return tmp.read_text()

value, hit = build_once(entry, build, read=lambda p: p.read_text())
print(value, end="")
"""


@pytest.mark.slow  # two Python processes racing for one entry
@pytest.mark.parametrize("mode", LOCK_MODES)
def test_two_processes_building_one_entry_build_it_once(tmp_path, mode):
    from tests.test_parallel import _two_builders

    out = _two_builders(tmp_path, BUILDER, env={"TCP_LOCK_MODE": mode})
    assert len((tmp_path / "counter.txt").read_text().split()) == 1  # one build
    assert [o for o, _ in out] == ["first half\nsecond half\n"] * 2  # both got the complete entry
    waits = [e for _, e in out if "waiting for" in e]
    assert len(waits) == 1 and str(tmp_path / "entry.txt") in waits[0], [e for _, e in out]
    assert not (tmp_path / "entry.txt.lock").exists()
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no private file left


KILLED_BUILDER = """
import sys, time
from pathlib import Path
from tcp.core.buildonce import build_once

def build(tmp):
    tmp.mkdir()
    (tmp / "half").write_text("half")
    Path(sys.argv[2]).touch()  # holding the lock, building
    time.sleep(600)

build_once(Path(sys.argv[1]), build, read=lambda p: "read", check="size")
"""


@pytest.mark.slow  # a real process killed while it builds
@pytest.mark.parametrize("mode", LOCK_MODES)
def test_a_builder_killed_mid_way_leaves_a_lock_and_a_partial_the_next_build_takes_over(tmp_path, mode, monkeypatch):
    entry, started = tmp_path / "entry", tmp_path / "started"
    env = {**os.environ, "TCP_LOCK_MODE": mode}
    p = subprocess.Popen([sys.executable, "-c", KILLED_BUILDER, str(entry), str(started)], env=env)
    deadline = time.monotonic() + 60
    while not started.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert started.exists()
    p.send_signal(signal.SIGKILL)  # SIGKILL runs no cleanup: the lock file and the private folder stay
    p.wait()
    assert io.lock_path(entry).exists() and not entry.exists()
    assert [q.name for q in tmp_path.iterdir() if q.name.endswith(".partial")], "the killed build's folder"
    monkeypatch.setenv("TCP_LOCK_MODE", mode)
    t = time.monotonic()
    value, hit = build_once(entry, write_folder({"whole": "yes"})[0], read_folder, check="size", timeout=30)
    assert (value, hit) == (["whole"], False) and time.monotonic() - t < 10
    assert listing(tmp_path) == ["entry", "started"]  # neither the dead lock nor its private folder is left
