"""Provenance of a run: the git commit of the code (and whether its tree was dirty), the data fingerprint, the
library versions (:func:`provenance`); and where and with how many threads a job ran (:func:`execution_tags`)."""

from __future__ import annotations

import os
import platform
import subprocess
from collections.abc import Iterable
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import tcp
from tcp.core.parallel import allocated_cpus, available_cores, thread_counts

SLURM_JOB_TAG = "tcp.slurm.job_id"
_GIT_TIMEOUT_S = 5.0
_VERSION_PACKAGES = {
    "version.tcp": ("tcp",),
    "version.torch": ("torch",),
    "version.gpytorch": ("gpytorch",),
    "version.numpy": ("numpy",),
    "version.opencv": (
        "opencv-python-headless",
        "opencv-python",
        "opencv-contrib-python-headless",
        "opencv-contrib-python",
    ),
    "version.mlflow": ("mlflow",),
}


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        done = subprocess.run(
            ["git", "--no-optional-locks", *args],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=_GIT_TIMEOUT_S,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout if done.returncode == 0 else None


def _source_dirs() -> list[Path]:
    """Where to look for the repository: the tcp package's folder first, then the CWD."""
    dirs = []
    if getattr(tcp, "__file__", None):
        dirs.append(Path(tcp.__file__).resolve().parent)
    dirs.append(Path.cwd())
    return dirs


def _git_state() -> tuple[str, str]:
    for start in _source_dirs():
        if not start.is_dir():
            continue
        commit = _git(["rev-parse", "HEAD"], start)
        if commit is None or not commit.strip():
            continue
        status = _git(["status", "--porcelain"], start)
        dirty = "unknown" if status is None else ("true" if status.strip() else "false")
        return commit.strip(), dirty
    return "unknown", "unknown"


def _package_version(names: Iterable[str]) -> str:
    for name in names:
        try:
            return version(name)
        except PackageNotFoundError:
            continue
    return "not installed"


def provenance(data_fingerprint: str | None) -> dict[str, str]:
    """Provenance tags for a run: code version, data fingerprint, library versions.

    Parameters
    ----------
    data_fingerprint : str or None
        Fingerprint of the input data; None is recorded as ``"unknown"``.

    Returns
    -------
    dict of str to str
        ``git.commit`` (of the repository holding the tcp source, else of the CWD; ``"unknown"``
        outside a git checkout), ``git.dirty`` (``"true"``/``"false"``, ``"unknown"`` without a
        checkout), ``data.fingerprint``, ``version.tcp``, ``version.torch``, ``version.gpytorch``,
        ``version.numpy``, ``version.opencv``, ``version.mlflow`` (``"not installed"`` when absent)
        and ``version.python``. Never raises.
    """
    commit, dirty = _git_state()
    tags = {
        "git.commit": commit,
        "git.dirty": dirty,
        "data.fingerprint": "unknown" if data_fingerprint is None else str(data_fingerprint),
    }
    for tag, names in _VERSION_PACKAGES.items():
        tags[tag] = _package_version(names)
    tags["version.python"] = platform.python_version()
    return tags


def slurm_job_id() -> str | None:
    """This process's SLURM job as ``squeue``/``sacct`` name it (``<array job>_<task>`` for an array task),
    or None outside SLURM."""
    array_job, task = os.environ.get("SLURM_ARRAY_JOB_ID"), os.environ.get("SLURM_ARRAY_TASK_ID")
    if array_job and task:
        return f"{array_job}_{task}"
    return os.environ.get("SLURM_JOB_ID") or None


def execution_tags() -> dict[str, str]:
    """Where and with how many threads a job ran: ``tcp.cpus`` (:func:`tcp.core.parallel.available_cores`, capped
    by a scheduler's allocation), ``tcp.threads.torch`` and ``tcp.threads.blas``, and inside SLURM
    ``tcp.slurm.job_id`` and ``tcp.slurm.cpus_per_task``."""
    threads = thread_counts()
    tags = {
        "tcp.cpus": str(available_cores()),
        "tcp.threads.torch": str(threads["torch"]),
        "tcp.threads.blas": str(threads["blas"]),
    }
    job = slurm_job_id()
    if job is not None:
        tags[SLURM_JOB_TAG] = job
        tags["tcp.slurm.cpus_per_task"] = str(allocated_cpus() or "")
    return tags
