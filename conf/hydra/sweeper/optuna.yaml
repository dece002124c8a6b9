# tcp's Optuna sweeper (src/hydra_plugins/tcp_sweeper; schema TcpOptunaSweeperConf): a search instead of a grid.
#   tcp train -m search=tnud_kernel split.validation_folds=3 hydra.sweeper.n_trials=20
# Each trial is scored on inner validation folds of the training rows (split.validation_folds >= 2, one outer
# split); the best setting is then refitted and scored once on the test rows. Rerunning the same command resumes
# the study (same storage and study name) and adds n_trials more (docs/experiments.md, "Searching instead of a grid").
defaults:
  - tcp_optuna_schema
  - _self_
n_trials: 10
n_jobs: 1            # trials per batch; hydra/launcher=joblib hydra.launcher.n_jobs=N runs a batch in parallel
direction: minimize
study_name: null     # null: <search>-<digest of the space and the fixed overrides>
storage: null        # null: sqlite optuna.db beside the tracking database (outputs/optuna.db); or a database URL
sampler:
  name: tpe          # tpe | random
  seed: ${seed}
  n_startup_trials: 10
enqueue: []          # settings tried first, e.g. [{tnud.cd_gate: 0.5, regressor/kernel: rbf}]
