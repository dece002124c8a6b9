"""``tcp train``: an experiment (or a sweep of them) as the Hydra app of :func:`tcp.experiment.run`."""

from __future__ import annotations

from tcp.cli.hydra_app import _override_key, hydra_command
from tcp.cli.hydra_place import hydra_place
from tcp.core.errors import ConfigError


def train(argv):
    """``tcp train``: the Hydra app of :func:`tcp.experiment.run` (:func:`hydra_command`). ``prepare.*`` (``tcp
    prepare``'s options; ``prepare: null`` in an experiment) is refused by name."""
    taken = [a for a in argv if _override_key(a).startswith("prepare.")]
    if taken:
        raise ConfigError(
            f"{taken[0]}: prepare.shard and prepare.shards are options of tcp prepare (which fills the "
            f"feature cache); tcp train does not take them"
        )

    def _train(cfg):
        # deferred: torch, GPyTorch and MLflow's tracking, for `tcp train` only
        from tcp.experiment import run, search_trial
        from tcp.core.parallel import size_threads_to_allocation

        size_threads_to_allocation()  # a scheduler's job (SLURM, submitit_local): threads = its allocated CPUs
        if searching():  # a trial of hydra/sweeper=optuna: its validation objective, and its test figure apart
            return search_trial(cfg, hydra_place())
        return run(cfg, hydra_place())  # where the job runs, read from Hydra here, once

    return hydra_command("tcp train", _train, argv)


def searching() -> bool:
    """Whether this Hydra job is a trial of tcp's search (``hydra/sweeper=optuna``: :mod:`hydra_plugins.tcp_sweeper`)."""
    from hydra.core.hydra_config import HydraConfig  # deferred: Hydra is heavy to import

    from tcp.search import SWEEPER_TARGET  # deferred: only a search job needs the sweeper's names

    if not HydraConfig.initialized():
        return False
    return str(HydraConfig.get().sweeper.get("_target_", "")) == SWEEPER_TARGET
