# @package _global_
# The thesis's CD_gate sweep (Tables 4.1, 4.3): tcp train -m sweep=cd_gate
hydra:
  sweeper:
    params:
      tnud.cd_gate: 0.35,0.4,0.45,0.5
