"""What the benchmarks that drive the ``tcp`` command share: finding it, running it, naming the machine."""

from __future__ import annotations

import platform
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
