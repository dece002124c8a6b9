"""The schema of tcp's Optuna sweeper, in Hydra's ConfigStore as ``hydra/sweeper/tcp_optuna_schema``; tcp's
defaults are ``conf/hydra/sweeper/optuna.yaml``, which starts from it (as the launchers' YAML files start from
theirs: :mod:`hydra_plugins.tcp_launcher.config`)."""

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore


@dataclass
class SamplerConf:
    name: str = "tpe"  # tpe | random
    seed: Optional[int] = None  # null: not reproducible; conf/hydra/sweeper/optuna.yaml sets ${seed}
    n_startup_trials: int = 10  # TPE: random trials before it models the space


@dataclass
class TcpOptunaSweeperConf:
    _target_: str = "hydra_plugins.tcp_sweeper.tcp_sweeper.TcpOptunaSweeper"
    n_trials: int = 10  # trials this command adds to the study
    n_jobs: int = 1  # trials asked at once and launched as one batch (hydra/launcher=joblib runs them in parallel)
    direction: str = "minimize"
    study_name: Optional[str] = None  # null: <search>-<digest of the space and the fixed overrides>
    storage: Optional[str] = None  # null: sqlite optuna.db beside the tracking database
    sampler: SamplerConf = field(default_factory=SamplerConf)
    enqueue: List[Dict[str, Any]] = field(default_factory=list)  # settings tried first, once per study
    params: Optional[Dict[str, str]] = None  # the space: key -> choice(...) | range(...) | interval(...)


ConfigStore.instance().store(group="hydra/sweeper", name="tcp_optuna_schema", node=TcpOptunaSweeperConf, provider="tcp")
