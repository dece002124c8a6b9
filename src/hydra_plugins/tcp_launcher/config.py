"""The schemas of tcp's submitit launchers, in Hydra's ConfigStore.

They extend hydra-submitit-launcher's own (every field it documents, checked by type) and point ``_target_``
at tcp's launchers. tcp's defaults are the YAML files ``conf/hydra/launcher/submitit_slurm.yaml`` and
``submitit_local.yaml``, which start from these schemas (``defaults: [tcp_submitit_slurm_schema, _self_]``).

hydra-core 1.3.8 and hydra-submitit-launcher 1.2.0 clash here: a YAML file named like a ConfigStore entry of
its group (the plugin stores ``hydra/launcher/submitit_slurm`` and ``submitit_local``) is "automatically
matched" to that entry, a behaviour Hydra deprecated in 1.1 but still applies, with a warning. The entry is
merged first, so a YAML that extends any other schema fails with "Merge error: LocalQueueConf is not a
subclass of TcpLocalQueueConf" (seen here; the "SlurmQueueConf is not a subclass of SlurmQueueConf" that
users report is the same merge). So this module, imported by Hydra's plugin discovery, takes the plugin's two entries
out of the ConfigStore after the plugin has stored them: ``hydra/launcher=submitit_slurm`` then finds tcp's
YAML alone. Both versions are pinned; tests/test_slurm.py checks the composed launcher config.
"""

from dataclasses import dataclass

from hydra.core.config_store import ConfigStore
from hydra_plugins.hydra_submitit_launcher.config import LocalQueueConf, SlurmQueueConf


@dataclass
class TcpSlurmQueueConf(SlurmQueueConf):
    _target_: str = "hydra_plugins.tcp_launcher.tcp_launcher.TcpSlurmLauncher"


@dataclass
class TcpLocalQueueConf(LocalQueueConf):
    _target_: str = "hydra_plugins.tcp_launcher.tcp_launcher.TcpLocalLauncher"


_launchers = ConfigStore.instance().repo["hydra"]["launcher"]  # the plugin's entries are stored on import above
for _name in ("submitit_slurm", "submitit_local"):
    _launchers.pop(f"{_name}.yaml", None)

ConfigStore.instance().store(group="hydra/launcher", name="tcp_submitit_slurm_schema", node=TcpSlurmQueueConf,
                             provider="tcp")
ConfigStore.instance().store(group="hydra/launcher", name="tcp_submitit_local_schema", node=TcpLocalQueueConf,
                             provider="tcp")
