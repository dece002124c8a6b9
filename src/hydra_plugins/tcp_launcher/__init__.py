"""tcp's submitit launchers for Hydra: ``hydra/launcher=submitit_slurm`` and ``submitit_local`` (see
:mod:`hydra_plugins.tcp_launcher.tcp_launcher`). A Hydra plugin must live in the ``hydra_plugins`` namespace
package; this one is installed with tcp."""
