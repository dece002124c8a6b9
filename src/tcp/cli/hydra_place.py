"""Where a Hydra job runs, read from Hydra once, at the top (:func:`hydra_place`), and passed down as a
:class:`tcp.core.jobplace.JobPlace`: the library below never looks Hydra up."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tcp.core.jobplace import JobPlace, SweepJob


def hydra_place() -> JobPlace:
    """The place of the Hydra job running now (:meth:`JobPlace.here` outside one): its launch folder
    (:func:`launch_dir`), its output folder and, in a multirun, its sweep job (:func:`sweep_job`)."""
    from hydra.core.hydra_config import HydraConfig  # deferred: Hydra is heavy to import

    if not HydraConfig.initialized():
        return JobPlace.here()
    return JobPlace(launch_dir=launch_dir(), output_dir=Path(HydraConfig.get().runtime.output_dir), sweep=sweep_job())


def launch_dir() -> Path:
    """The CWD Hydra was launched from when inside a Hydra app, else the CWD."""
    from hydra.core.hydra_config import HydraConfig  # deferred: Hydra is heavy to import
    from omegaconf.errors import OmegaConfBaseException

    if HydraConfig.initialized():
        try:
            cwd = HydraConfig.get().runtime.cwd
        except (AttributeError, OmegaConfBaseException):  # an incomplete hydra node (no runtime.cwd): the CWD
            cwd = None
        if cwd:
            return Path(cwd)
    return Path.cwd()


def sweep_job() -> SweepJob | None:
    """``(sweep dir, job num, override dirname)`` when running as a job of a Hydra multirun."""
    from hydra.core.hydra_config import HydraConfig  # deferred: Hydra is heavy to import
    from hydra.types import RunMode

    if not HydraConfig.initialized():
        return None
    hydra_cfg = HydraConfig.get()
    if hydra_cfg.mode != RunMode.MULTIRUN:
        return None
    sweep_dir = Path(str(hydra_cfg.sweep.dir))
    if not sweep_dir.is_absolute():  # relative to the launch dir, also under hydra.job.chdir=true
        sweep_dir = launch_dir() / sweep_dir
    job: Any = hydra_cfg.job  # a DictConfig
    return SweepJob(sweep_dir, str(job.get("num", "")), str(job.get("override_dirname", "") or ""))
