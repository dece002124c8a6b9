"""``tcp sweep status|collect|cancel SWEEP_DIR``: a SLURM or submitit_local sweep after its submitter has gone
(:mod:`tcp.reporting.tracking.collect`)."""

from __future__ import annotations


def sweep(argv):
    # deferred: MLflow, for `tcp sweep` only
    from tcp.reporting.tracking.collect import main as sweep_main

    return sweep_main(argv)
