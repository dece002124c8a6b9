"""tcp-lbp: a multi-scale uniform LBP histogram descriptor, registered as ``descriptor=lbp``."""

from tcp_lbp.lbp import Lbp, LbpConfig, lbp_dim, lbp_feature_names, lbp_histogram, multiscale_lbp, stage_specs

__all__ = ["Lbp", "LbpConfig", "lbp_dim", "lbp_feature_names", "lbp_histogram", "multiscale_lbp", "stage_specs"]
