# @package _global_
# A search over TNUD's CD gate and the GP kernel (tcp train -m search=tnud_kernel split.validation_folds=3),
# in Hydra's sweep syntax: interval(low,high) a float range, choice(a,b,...) a category,
# tag(log, interval(...)) a log scale, range(a,b) integers. Any config key (a group too) can be searched.
defaults:
  - override /hydra/sweeper: optuna
hydra:
  sweeper:
    params:
      tnud.cd_gate: interval(0.3, 0.6)
      regressor/kernel: choice(rbf, matern32, matern52, rq)
