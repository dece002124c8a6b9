"""Reporting: MLflow tracking of runs and sweeps (:mod:`tcp.reporting.tracking`), reports and figures
(:mod:`tcp.reporting.report`, :mod:`tcp.reporting.figures`) and ``tcp compare``
(:mod:`tcp.reporting.compare`).

May import everything below it (online, model, sim, data, the kernels); must not import the experiment or
the CLI.
"""
