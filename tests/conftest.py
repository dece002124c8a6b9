"""Shared fixtures: one temporary cache for the whole session, so tests never touch the user's cache."""

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _share_the_cores_among_xdist_workers() -> None:
    """Under pytest-xdist (``make test``), give each worker, and every process its tests start, its share of
    the cores for BLAS, OpenMP and torch threads, as joblib does for its workers: otherwise two workers on
    two cores run four compute threads that spin against each other. A limit the user set is kept. Set
    here, before the tests import numpy or torch, which read these variables once."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT") or 0)
    if workers > 1:
        from tcp.core.parallel import available_cores  # imports neither numpy nor torch

        share = str(max(1, available_cores() // workers))
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, share)


_share_the_cores_among_xdist_workers()


@pytest.fixture(scope="session", autouse=True)
def session_cache(tmp_path_factory):
    """The cache of the whole test run. Under pytest-xdist its workers share it (each worker's base
    temporary folder is a sub-folder of the run's): a simulated data set or feature entry is built once per
    run, by whichever worker needs it first, while the others wait on the entry's lock (tcp.core.io.file_lock)."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    d = root / "tcp-cache"
    d.mkdir(exist_ok=True)
    old = os.environ.get("TCP_CACHE_DIR")
    os.environ["TCP_CACHE_DIR"] = str(d)
    yield d
    if old is None:
        os.environ.pop("TCP_CACHE_DIR", None)
    else:
        os.environ["TCP_CACHE_DIR"] = old


LONGEST_FIRST = (
    # all slow (whole training runs, servers, sweeps, fuzzing): ranked by what they run, not timed here
    "tests/test_sim_meaningful.py",
    "tests/test_end_to_end.py",
    "tests/test_tracking_postgres.py",
    "tests/test_tracking_server.py",
    "tests/test_fuzz.py",
    "tests/test_cnn.py",
    "tests/test_predict.py",
    "tests/test_ros.py",  # ~75 s beside the trained model, mostly waiting on roscore, the node and rosbag play
    "tests/test_serving.py",
    "tests/test_compare.py",
    "tests/test_prepare.py",
    "tests/test_writes.py",
    "tests/test_rosbag.py",
    "tests/test_view.py",
    "tests/test_sim.py",
    "tests/test_figures.py",
    # make test-fast's longest, by --durations on the 2-core AMD EPYC VM: 8 to 26 s each of its ~250 s
    "tests/test_sfta.py",
    "tests/test_intervals.py",
    "tests/test_parallel.py",
    "tests/test_config_validation.py",
    "tests/test_stage_contract.py",
    "tests/test_slurm.py",
    "tests/test_config.py",
    "tests/test_model_bombs.py",
    "tests/test_cache_heal.py",
    "tests/test_gp_start.py",
    "tests/test_sources.py",
    "tests/test_compat.py",
)
"""The test files that take longest, run first.

Under ``--dist loadfile`` pytest-xdist hands out whole files in the collected order (``make test`` passes
``--no-loadscope-reorder``: by default xdist orders files by their number of tests, which sent the few long
tests of test_model_bombs, test_gp_start, test_cache_heal and test_compat out last). A long file handed out
last keeps one worker busy while the other has nothing left. Longest first, short files last, is the
longest-processing-time rule of scheduling: the workers end at most about a short file apart. Only the order
changes; a file's tests stay together and in their order."""


def pytest_collection_modifyitems(config, items):
    """A test that starts the ``tcp`` console script or runs a command in the kept ``tcp`` process (it asks for
    :func:`tcp_exe` or :func:`tcp_session`) runs a whole command end to end: it is marked ``slow``, and ``make
    test-fast`` (``-m "not slow"``) leaves it to ``make test``. The files of :data:`LONGEST_FIRST` go first, in
    its order; the others keep theirs."""
    for item in items:
        if {"tcp_exe", "tcp_session"} & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
    first = {name: i for i, name in enumerate(LONGEST_FIRST)}

    def rank(item) -> int:
        path = Path(str(item.path)).resolve()
        name = path.relative_to(REPO).as_posix() if path.is_relative_to(REPO) else str(path)
        return first.get(name, len(first))

    items.sort(key=rank)  # stable: within a file, and among the other files, the collected order


@pytest.fixture(scope="session")
def tcp_exe():
    exe = Path(sys.executable).with_name("tcp")
    assert exe.exists(), f"the tcp console script is not installed beside {sys.executable}"
    return str(exe)


@pytest.fixture(scope="session")
def tcp_session(tmp_path_factory):
    """``tcp`` commands run through ``tcp.cli.main`` in one Python process kept for the test run (per
    pytest-xdist worker), which pays for tcp's, torch's and MLflow's imports once instead of once per command
    (``tests/tcp_session.py``: what it keeps apart between commands, and what needs a process of its own)."""
    from tests.tcp_session import TcpSession

    session = TcpSession(tmp_path_factory.mktemp("tcp-session") / "child.log")
    yield session
    session.close()


@pytest.fixture(scope="session")
def trained(tmp_path_factory):
    """A tiny simulated run, its samples, and a model fitted and saved as tcp.experiment saves it: built once
    per test run for the prediction, serving and fuzz tests. Treat it as read-only (write edited copies
    elsewhere, as ``tests.helpers.rewrite_model`` does)."""
    import dataclasses

    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from tcp.core import plugins
    from tcp.cli import conf_dir
    from tcp.data.dataset import build_samples
    from tcp.data.runlog import read_runlog
    from tcp.experiment import STAGE_KINDS, build_stages
    from tcp.model.gated import GatedModel
    from tcp.sim import sim_small_config, simulate_run

    d = tmp_path_factory.mktemp("predict")
    run_path = simulate_run(dataclasses.replace(sim_small_config(), frames_per_run=8), 0, d / "runs")
    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_small"])
    stages = build_stages(cfg)
    stage_cfgs = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in STAGE_KINDS}
    samples = build_samples(
        [run_path], stages, stage_cfgs, OmegaConf.to_container(cfg.pairing), workers=1, progress=False
    )
    label = samples.labels(stages["tnud"])
    model = GatedModel(stages["regressor"], min_class_samples=4, gated=True).fit(samples.X, samples.y, label)
    run = read_runlog(run_path)
    meta = {
        "stages": stage_cfgs,
        "regressor": OmegaConf.to_container(cfg.regressor, resolve=True),
        "tnud_enabled": True,
        "calibration": run.calibration.to_dict(),
        "robot": run.robot.to_dict(),
        "feature_names": list(samples.feature_names),
        "combine": cfg.pairing.combine,
    }
    model_path = model.save(d / "model.npz", meta=meta)
    return {
        "dir": d,
        "run": run_path,
        "samples": samples,
        "label": label,
        "model": model,
        "model_path": model_path,
        "meta": meta,
    }
