"""tcp's Optuna sweeper for Hydra: ``hydra/sweeper=optuna`` (see :mod:`hydra_plugins.tcp_sweeper.tcp_sweeper`).
A Hydra plugin must live in the ``hydra_plugins`` namespace package; this one is installed with tcp."""
