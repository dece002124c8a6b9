"""The schemas of tcp's submitit launchers, in Hydra's ConfigStore.

They extend hydra-submitit-launcher's own (every field it documents, checked by type) and point ``_target_``
at tcp's launchers. tcp's defaults are the YAML files ``conf/hydra/launcher/submitit_slurm.yaml`` and
``submitit_local.yaml``, which start from these schemas (``defaults: [tcp_submitit_slurm_schema, _self_]``).

hydra-core 1.3.8 and hydra-submitit-launcher 1.2.0 clash here, two ways:

* a YAML file named like a ConfigStore entry of its group (the plugin stores ``hydra/launcher/submitit_slurm``
  and ``submitit_local``) is "automatically matched" to that entry, a behaviour Hydra deprecated in 1.1 but
  still applies: the entry is merged first, so a YAML that extends any other schema fails with "Merge error:
  LocalQueueConf is not a subclass of TcpLocalQueueConf" (seen here);
* Hydra's plugin scan executes every module under ``hydra_plugins`` again, even one already imported, so the
  plugin's ``config.py`` runs twice and stores a second ``SlurmQueueConf`` class: a schema made from the first
  then meets an entry of the second ("SlurmQueueConf is not a subclass of SlurmQueueConf", seen here when this
  package came before the plugin's on the path).

So tcp takes the plugin's two entries out of the ConfigStore once the scan is over, whatever order it ran in:
:class:`TcpLauncherConfigs` is a search-path plugin, and Hydra calls every search-path plugin after the scan,
each time it builds a config search path (``tcp train``, the compose API, a job). ``hydra/launcher=submitit_slurm``
then finds tcp's YAML alone. Both versions are pinned; tests/test_slurm.py composes both launchers, also with
this package first on the path.
"""

from dataclasses import dataclass
from enum import Enum
from typing import Optional

from hydra.core.config_search_path import ConfigSearchPath
from hydra.core.config_store import ConfigStore
from hydra.plugins.search_path_plugin import SearchPathPlugin
from hydra_plugins.hydra_submitit_launcher.config import LocalQueueConf, SlurmQueueConf

PLUGIN_ENTRIES = ("submitit_slurm.yaml", "submitit_local.yaml")


class OnInterrupt(Enum):
    """What the submitter does with its jobs when it gets SIGINT (Ctrl-C) or SIGTERM."""

    cancel = "cancel"  # cancel the jobs that have not ended, close their runs KILLED, exit 130 / 143
    leave = "leave"  # leave them running, say how to follow and collect them (tcp sweep), exit 130 / 143


@dataclass
class TcpSlurmQueueConf(SlurmQueueConf):
    _target_: str = "hydra_plugins.tcp_launcher.tcp_launcher.TcpSlurmLauncher"
    # seconds before the time limit at which SLURM signals the job; unset: a tenth of the limit, 10 s to 120 s
    # (tcp_launcher.timeout_signal_delay), and a value that is not below the limit is refused
    signal_delay_s: Optional[int] = None
    on_interrupt: OnInterrupt = OnInterrupt.cancel


@dataclass
class TcpLocalQueueConf(LocalQueueConf):
    _target_: str = "hydra_plugins.tcp_launcher.tcp_launcher.TcpLocalLauncher"
    on_interrupt: OnInterrupt = OnInterrupt.cancel


def drop_plugin_entries() -> None:
    """Take hydra-submitit-launcher's ``hydra/launcher/submitit_{slurm,local}`` out of the ConfigStore (its
    repository is a plain nested dict in hydra-core 1.3.8)."""
    launchers = ConfigStore.instance().repo.get("hydra", {}).get("launcher", {})
    for name in PLUGIN_ENTRIES:
        launchers.pop(name, None)


class TcpLauncherConfigs(SearchPathPlugin):
    """Runs after Hydra's plugin scan, before any config is composed: see the module docstring."""

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        drop_plugin_entries()


drop_plugin_entries()
ConfigStore.instance().store(
    group="hydra/launcher", name="tcp_submitit_slurm_schema", node=TcpSlurmQueueConf, provider="tcp"
)
ConfigStore.instance().store(
    group="hydra/launcher", name="tcp_submitit_local_schema", node=TcpLocalQueueConf, provider="tcp"
)
