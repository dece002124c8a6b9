"""``hydra/sweeper=optuna``: tcp's Hydra sweeper over Optuna 5's ask-and-tell API.

Hydra's own ``hydra-optuna-sweeper`` 1.3.0 requires ``optuna<3``, and Optuna before 3.1 does not run with
SQLAlchemy 2 (which MLflow 3 brings), so its storage and resume would break; this one is a thin layer: it builds
the configured launcher, as Hydra's basic sweeper does, and hands the search to
:func:`tcp.search.driver.run_search` (the space, the study, the trials, the refit, MLflow).
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional

from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig


class TcpOptunaSweeper(Sweeper):
    """Runs ``n_trials`` trials of the study named by the config through the configured launcher."""

    def __init__(self, **options: Any) -> None:
        super().__init__()
        self.options: Dict[str, Any] = options
        self.config: Optional[DictConfig] = None
        self.hydra_context: Optional[HydraContext] = None
        self.launcher: Any = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        from hydra.core.plugins import Plugins

        self.config, self.hydra_context = config, hydra_context
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config
        )

    def sweep(self, arguments: List[str]) -> Any:
        from omegaconf import OmegaConf

        from tcp.search.driver import run_search

        assert self.config is not None and self.hydra_context is not None
        options = OmegaConf.to_container(OmegaConf.create(self.options), resolve=True)
        assert isinstance(options, dict)
        return run_search(self.config, self.launcher, self.hydra_context.config_loader, arguments, options)
