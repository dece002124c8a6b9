# @package _global_
# SFTA, LBP and CNN texture descriptors on the default data, each with and without TNUD: every job fits
# the TNUD-gated GPs and the pooled no-TNUD GP on the same training samples and reports both on the same
# test samples, so one job per descriptor covers both. Run with
#   tcp train -m experiment=compare_descriptors        then   tcp compare <parent run id>
# (the lbp and cnn descriptors come from the plugins/lbp and plugins/cnn distributions, installed by make).
hydra:
  sweeper:
    params:
      descriptor: sfta,lbp,cnn
