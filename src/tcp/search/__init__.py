"""Searches instead of grids: ``tcp train -m search=NAME`` (``hydra/sweeper=optuna``), an Optuna study over any
config option, scored on inner validation folds only.

The Hydra plugin (:mod:`hydra_plugins.tcp_sweeper`) is a thin layer: :func:`tcp.search.driver.run_search` does
the work, over :mod:`tcp.search.space` (Hydra's sweep syntax as Optuna distributions), :mod:`tcp.search.study`
(the study, its storage, its seeded sampler, each trial's end) and :mod:`tcp.search.tracking` (the parent and
child runs in MLflow). A trial's job returns :func:`tcp.experiment.search_trial`'s result.
"""

SWEEPER_TARGET = "hydra_plugins.tcp_sweeper.tcp_sweeper.TcpOptunaSweeper"
"""``hydra.sweeper._target_`` of a search: a job under it is a trial (:func:`tcp.cli.train.searching`)."""
