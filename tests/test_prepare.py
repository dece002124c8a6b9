"""`tcp prepare`: the feature cache of train's config filled in sharded jobs, so that `tcp train` only reads it.

The slow tests start `tcp` on an empty cache of their own. Two of them count the builds with a
``sitecustomize`` hook put on the jobs' PYTHONPATH (every process `tcp` starts imports it): it wraps the
simulator's build of a data set and the stages' build of one run's cache entry, and appends a line per call
to a log file, whichever process makes it.
"""

import json
import os
import subprocess
import textwrap
from collections import Counter
from pathlib import Path

import pytest

from tcp.cli.hydra_app import split_hydra_argv
from tcp.cli.prepare import expand_jobs, prepare_overrides
from tcp.data.featurecache import shard_runs
from tcp.core.errors import ConfigError
from tcp.experiment import check_prepare, prepare_line, prepare_summary

# sim_small (one run of 72 frames) with three short runs: enough to shard, quick to simulate
SMALL = ["data=sim_small", "+data.sim.n_runs=3", "+data.sim.frames_per_run=24", "progress=false"]

HOOK = textwrap.dedent("""
    import os

    if os.environ.get("TCP_TEST_BUILD_LOG"):
        import tcp.data.featurecache as _features
        import tcp.sim.source as _source

        def _note(what):
            with open(os.environ["TCP_TEST_BUILD_LOG"], "a") as f:
                f.write(f"{what} {os.getpid()}\\n")

        _simulate_into, _process_run = _source._simulate_into, _features.process_run

        def _simulate_counted(root, *args, **kwargs):
            _note(f"simulate {root.name}")
            return _simulate_into(root, *args, **kwargs)

        def _build_counted(run, *args, **kwargs):
            _note(f"build {run.name}")
            return _process_run(run, *args, **kwargs)

        _source._simulate_into, _features.process_run = _simulate_counted, _build_counted
""")


# -- shards ----------------------------------------------------------------------------------------------------


def test_shards_partition_the_runs_exactly_in_sorted_order():
    names = ("run_007", "b/run_000", "run_010", "a/run_003", "run_001", "run_002", "z")
    runs = [Path(f"/data/{name}") for name in names]
    ordered = sorted(runs, key=str)
    for shards in range(1, 10):
        parts = [shard_runs(runs, i, shards) for i in range(shards)]
        flat = [p for part in parts for p in part]
        assert sorted(flat, key=str) == ordered and len(flat) == len(set(flat)) == len(runs)  # union all, disjoint
        assert parts == [ordered[i::shards] for i in range(shards)]
        assert parts == [shard_runs(list(reversed(runs)), i, shards) for i in range(shards)]  # not the input order
        assert max(map(len, parts)) - min(map(len, parts)) <= 1  # as even as whole runs allow
    assert shard_runs(runs, 3, 8) == [ordered[3]] and shard_runs(runs, 7, 8) == []


@pytest.mark.parametrize("shard, shards", [(2, 2), (-1, 2), (0, 0), (True, 2), (0, 1.5)])
def test_shard_runs_refuses_a_share_that_does_not_exist(shard, shards):
    with pytest.raises(ValueError, match="shard"):
        shard_runs([Path("a"), Path("b")], shard, shards)


@pytest.mark.parametrize(
    "node, message",
    [
        (
            {"shard": 4, "shards": 4},
            "prepare.shard=4 is out of range; allowed: an integer with 0 <= shard < prepare.shards (4)",
        ),
        ({"shard": -1, "shards": 2}, "prepare.shard=-1 is out of range"),
        ({"shard": 0, "shards": 0}, "prepare.shards=0 is out of range; allowed: an integer >= 1"),
        ({"shard": 0, "shards": -3}, "prepare.shards=-3 is out of range"),
    ],
)
def test_a_bad_share_is_a_config_error_naming_the_field(node, message):
    with pytest.raises(ConfigError) as e:
        check_prepare(node)
    assert message in str(e.value)


def test_a_good_share_and_an_experiment_without_one():
    assert check_prepare({"shard": 3, "shards": 4}) == (3, 4)
    assert check_prepare(None) == (0, 1)  # tcp train's prepare: null


# -- the command line ----------------------------------------------------------------------------------------


def test_jobs_expands_to_a_joblib_multirun_of_the_shares():
    assert expand_jobs(["data=sim_small", "--jobs", "4"]) == [
        "-m",
        "data=sim_small",
        "prepare.shards=4",
        "prepare.shard=range(4)",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=4",
    ]
    assert expand_jobs(["--jobs=2", "-m"]) == [
        "-m",
        "prepare.shards=2",
        "prepare.shard=range(2)",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
    ]
    # a launcher of the user's keeps its own settings; joblib named by the user gets the job count unless set
    other = expand_jobs(["--jobs", "3", "hydra/launcher=submitit_local"])
    assert other[-2:] == ["prepare.shards=3", "prepare.shard=range(3)"] and "hydra/launcher=joblib" not in other
    assert expand_jobs(["--jobs", "3", "hydra/launcher=joblib"])[-1] == "hydra.launcher.n_jobs=3"
    assert "hydra.launcher.n_jobs=3" not in expand_jobs(["--jobs", "3", "hydra.launcher.n_jobs=1"])
    assert expand_jobs(["data=sim_small", "-m", "seed=1,2"]) == ["data=sim_small", "-m", "seed=1,2"]  # as given


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--jobs", "0"], "--jobs='0': expected an integer >= 1"),
        (["--jobs", "two"], "--jobs='two'"),
        (["--jobs"], "--jobs='': expected an integer >= 1"),
        (
            ["--jobs", "2", "prepare.shard=1"],
            "--jobs 2 sets prepare.shard and prepare.shards: give either --jobs or 'prepare.shard=1'",
        ),
    ],
)
def test_bad_jobs_are_config_errors(argv, message):
    with pytest.raises(ConfigError) as e:
        expand_jobs(argv)
    assert message in str(e.value)


def test_prepare_adds_its_node_and_folders_and_turns_tracking_off_after_the_users_overrides():
    out = prepare_overrides(["seed=3", "--cfg", "job", "tracking=server"])
    assert out[:2] == ["--cfg", "job"]  # flags first: Hydra's parser refuses overrides on both sides of a flag
    assert out[2:4] == ["seed=3", "tracking=server"]
    assert out[-2:] == ["+prepare=default", "tracking.enabled=false"]
    assert "hydra.run.dir=outputs/prepare/${now:%Y-%m-%d_%H-%M-%S}" in out
    mine = prepare_overrides(["hydra.run.dir=/tmp/mine"])
    assert [a for a in mine if a.startswith("hydra.run.dir=")] == ["hydra.run.dir=/tmp/mine"]
    flags, overrides = split_hydra_argv(["a=1", "-m", "b=2,3", "--info", "defaults"])
    assert flags == ["-m", "--info", "defaults"] and overrides == ["a=1", "b=2,3"]


def test_the_summary_counts_and_its_line():
    from tcp.data.featurecache import PreparedRun

    done = [
        PreparedRun("run_000", "/d/run_000", "built", 24, 2.0, "/c/a.npz"),
        PreparedRun("run_002", "/d/run_002", "cached", 30, 0.1, "/c/b.npz"),
        PreparedRun("run_004", "/d/run_004", "built", 16, 1.0, "/c/c.npz"),
    ]
    s = prepare_summary(done, 0, 2, 5, 4.0, "/c")
    assert s["built"] == {"runs": 2, "frames": 40} and s["cached"] == {"runs": 1, "frames": 30}
    assert s["skipped"] == {"runs": 2} and s["built_frames_per_s"] == 10.0 and len(s["entries"]) == 3
    assert prepare_line(s) == (
        "tcp prepare: shard 0/2: built 2 runs (40 frames), already cached 1 run (30 frames), "
        "skipped 2 runs (other shards); 4.0 s, 10.0 frames/s built; cache /c"
    )


def test_train_refuses_prepares_options(capsys):
    from tcp.cli import main

    assert main(["train", "data=sim_small", "prepare.shards=2"]) == 1
    err = capsys.readouterr().err
    assert err.startswith(
        "tcp train: error: prepare.shards=2: prepare.shard and prepare.shards are options of tcp prepare"
    )


# -- end to end ----------------------------------------------------------------------------------------------


def _env(cache: Path, hook_dir: Path | None = None, log: Path | None = None) -> dict:
    env = dict(os.environ, TCP_CACHE_DIR=str(cache))
    if hook_dir is not None:
        hook_dir.mkdir(exist_ok=True)
        (hook_dir / "sitecustomize.py").write_text(HOOK)
        env["PYTHONPATH"] = os.pathsep.join([str(hook_dir), *filter(None, [os.environ.get("PYTHONPATH")])])
        env["TCP_TEST_BUILD_LOG"] = str(log)
    return env


def _tcp(exe, *args, cwd, env):
    r = subprocess.run([exe, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


def _summaries(cwd: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((cwd / "outputs" / "prepare").rglob("prepare.json"))]


def _builds(log: Path) -> Counter:
    return Counter(" ".join(line.split()[:2]) for line in log.read_text().splitlines()) if log.exists() else Counter()


def test_a_sharded_prepare_on_a_cold_cache_then_train_reads_only_the_cache(tcp_exe, tmp_path):
    cache, log = tmp_path / "cache", tmp_path / "builds.log"
    env = _env(cache, tmp_path / "hook", log)
    r = _tcp(tcp_exe, "prepare", "--jobs", "2", *SMALL, cwd=tmp_path, env=env)
    lines = [line for line in r.stdout.splitlines() if line.startswith("tcp prepare: shard ")]
    assert sorted(line[:22] for line in lines) == ["tcp prepare: shard 0/2", "tcp prepare: shard 1/2"]
    jobs = sorted(_summaries(tmp_path), key=lambda s: s["shard"])
    assert [(s["shard"], s["shards"], s["runs"]) for s in jobs] == [(0, 2, 3), (1, 2, 3)]
    names = [[e["run"] for e in s["entries"]] for s in jobs]
    assert names == [["run_000", "run_002"], ["run_001"]]  # runs 0::2 and 1::2 of the sorted run logs
    assert [s["built"]["runs"] for s in jobs] == [2, 1] and [s["cached"]["runs"] for s in jobs] == [0, 0]
    assert [s["skipped"]["runs"] for s in jobs] == [1, 2]
    assert sum(s["built"]["frames"] for s in jobs) == 3 * 24
    entries = sorted(Path(e["cache_file"]) for s in jobs for e in s["entries"])
    assert entries == sorted((cache / "features").rglob("*.npz"))  # the files, and nothing else
    builds = _builds(log)  # both jobs needed the simulated data set: one simulated it, the other waited
    assert sum(n for k, n in builds.items() if k.startswith("simulate ")) == 1
    assert {k: n for k, n in builds.items() if k.startswith("build ")} == {f"build run_00{i}": 1 for i in range(3)}

    log.unlink()
    _tcp(tcp_exe, "train", *SMALL, "tracking=none", cwd=tmp_path, env=env)
    (report,) = (tmp_path / "outputs" / "runs").rglob("report.json")
    assert json.loads(report.read_text())["cache"] == {"hits": 3, "misses": 0}
    assert _builds(log) == Counter()  # train simulated nothing and built no entry


def test_two_jobs_racing_on_a_cold_cache_build_each_entry_once(tcp_exe, tmp_path):
    """Two jobs of the same share (two users preparing one config at once) need the same simulated data set
    and the same entries at the same time: each is built once, by one of them, and the other reads it."""
    cache, log = tmp_path / "cache", tmp_path / "builds.log"
    env = _env(cache, tmp_path / "hook", log)
    small = ["data=sim_small", "+data.sim.n_runs=2", "+data.sim.frames_per_run=16", "progress=false"]
    _tcp(
        tcp_exe,
        "prepare",
        "-m",
        "prepare.shard=0,0",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
        *small,
        cwd=tmp_path,
        env=env,
    )
    builds = _builds(log)
    assert sum(n for k, n in builds.items() if k.startswith("simulate ")) == 1, builds
    built = {k: n for k, n in builds.items() if k.startswith("build ")}
    assert built == {"build run_000": 1, "build run_001": 1}, builds
    jobs = _summaries(tmp_path)
    assert len(jobs) == 2 and all(s["built"]["runs"] + s["cached"]["runs"] == 2 for s in jobs)
    assert sum(s["built"]["runs"] for s in jobs) == 2 and sum(s["cached"]["runs"] for s in jobs) == 2
    assert len(list((cache / "features").rglob("*.npz"))) == 2 and not list(cache.rglob("*.lock"))
    assert len([p for p in (cache / "sim").iterdir() if (p / "COMPLETE").is_file()]) == 1
    assert not [p for p in (cache / "sim").iterdir() if p.name.endswith(".partial")]


def test_a_bad_shard_fails_before_any_data(tcp_exe, tmp_path):
    env = _env(tmp_path / "cache")
    r = subprocess.run(
        [tcp_exe, "prepare", *SMALL, "prepare.shards=2", "prepare.shard=2"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 1
    assert r.stderr.strip().splitlines()[-1] == (
        "tcp prepare: error: prepare.shard=2 is out of range; allowed: an integer with 0 <= shard < prepare.shards (2)"
    )
    assert not (tmp_path / "cache" / "sim").exists()  # nothing simulated
