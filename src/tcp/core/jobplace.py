"""Where a job runs: the folder it was launched from, the folder it writes into, and (in a Hydra multirun)
which sweep job it is. Hydra knows these; the Hydra apps (:mod:`tcp.cli.hydra_place`) read them once and pass
a :class:`JobPlace` down, so that nothing below the command line looks Hydra up. Outside Hydra (a library call)
:meth:`JobPlace.here` is the working directory and a fresh output folder per run."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple


class SweepJob(NamedTuple):
    """One job of a Hydra multirun: the sweep's folder (absolute), the job's number and its overrides
    (``hydra.job.override_dirname``)."""

    sweep_dir: Path
    num: str
    override_dirname: str


@dataclass(frozen=True)
class JobPlace:
    """Where a job runs.

    ``launch_dir`` is the folder the job was launched from (Hydra's ``runtime.cwd``, the same for a sweep's
    parent and its jobs, also under ``hydra.job.chdir=true``): the default MLflow store lives under it.
    ``output_dir`` is the job's own folder (Hydra's ``runtime.output_dir``); None outside Hydra, where every
    :meth:`output` call makes a fresh one. ``sweep`` is set for a job of a multirun.
    """

    launch_dir: Path
    output_dir: Path | None = None
    sweep: SweepJob | None = None

    @classmethod
    def here(cls) -> JobPlace:
        """Outside Hydra: launched from the working directory, a fresh output folder per run, no sweep."""
        return cls(launch_dir=Path.cwd())

    def output(self) -> Path:
        """The job's output folder: ``output_dir``, or a new ``outputs/runs/<time>[-<n>]`` under the working
        directory (:func:`fresh_dir`), so that two runs outside Hydra never share (or overwrite) one folder."""
        return self.output_dir if self.output_dir is not None else fresh_dir(Path("outputs/runs"))


def fresh_dir(root: Path) -> Path:
    """Create and return a new folder ``root/<YYYY-mm-dd_HH-MM-SS>[-<n>]`` that did not exist before."""
    stamp = time.strftime("%Y-%m-%d_%H-%M-%S")
    n = 0
    while True:
        d = root / (stamp if n == 0 else f"{stamp}-{n}")
        try:
            d.mkdir(parents=True, exist_ok=False)
            return d
        except FileExistsError:
            n += 1
