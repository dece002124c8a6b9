# Hydra's own settings: outputs under ./outputs, no change of working directory, MLflow parent run
# per multirun.
run:
  dir: outputs/runs/${now:%Y-%m-%d_%H-%M-%S}
sweep:
  dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
  subdir: ${hydra.job.num}
job:
  chdir: false
callbacks:
  mlflow:
    _target_: tcp.reporting.tracking.sweep.MlflowSweepCallback
