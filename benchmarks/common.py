"""What the benchmarks that drive the ``tcp`` command share: finding it, running it, naming the machine."""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path


def tcp_exe() -> str:
    """The ``tcp`` console script beside this interpreter (else ``tcp`` on the PATH)."""
    exe = Path(sys.executable).with_name("tcp")
    return str(exe) if exe.exists() else "tcp"


def run(cmd, cwd=None) -> float:
    """Wall time of ``cmd``; on failure its output's tail is printed and the benchmark exits naming the command."""
    t = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        sys.stdout.write(proc.stdout[-4000:])
        raise SystemExit(f"{' '.join(cmd)} failed with exit code {proc.returncode}")
    return wall


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def argv_value(name, default):
    """Value of ``--name X`` in argv (before argparse: the pinning happens before numpy is imported)."""
    argv = sys.argv[1:]
    for i, a in enumerate(argv):
        if a == name and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith(name + "="):
            return a.split("=", 1)[1]
    return default


def pin_to_one_core(script: str) -> None:
    """One thread for numpy and OpenCV, and this process re-executed under ``taskset -c CPU`` (``--cpu``, default 0;
    ``--no-pin`` leaves it unpinned): call it before numpy is imported."""
    for v in _THREAD_VARS:
        os.environ[v] = "1"
    if os.environ.get("TCP_BENCH_PINNED") == "1" or "--no-pin" in sys.argv[1:]:
        return
    taskset = shutil.which("taskset")
    if taskset is None:
        print("note: taskset not found, running unpinned", file=sys.stderr)
        return
    env = dict(os.environ, TCP_BENCH_PINNED="1")
    cpu = str(argv_value("--cpu", "0"))
    os.execve(taskset, [taskset, "-c", cpu, sys.executable, os.path.abspath(script), *sys.argv[1:]], env)


def default_samples(overrides=(), progress=False):
    """The default experiment's samples (``tcp train`` with no overrides, or with Hydra ``overrides``), its built
    stages, its regressor factory and its ``min_class_samples``: tcp's own sample build from the composed config.
    The feature cache is the user's (``$TCP_CACHE_DIR`` moves it); the data are simulated first if not there."""
    from hydra import compose, initialize_config_dir  # deferred: this module is standard library at import
    from hydra.utils import instantiate

    from tcp.cli import conf_dir
    from tcp.core import plugins
    from tcp.data.dataset import build_samples
    from tcp.data.sources import resolve_runs
    from tcp.experiment import STAGE_KINDS, build_stages, container

    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=list(overrides))
    stages = build_stages(cfg)
    paths = resolve_runs(container(cfg.data), container(cfg.robot), progress=progress)
    samples = build_samples(
        paths, stages, {k: container(cfg[k]) for k in STAGE_KINDS}, container(cfg.pairing), progress=False
    )
    factory = lambda: instantiate(cfg.regressor)  # noqa: E731
    return samples, stages, factory, int(cfg.get("min_class_samples", 10))
