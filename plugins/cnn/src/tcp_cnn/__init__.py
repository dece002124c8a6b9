"""tcp-cnn: a small CNN descriptor trained from scratch on the ROI patches, registered as ``descriptor=cnn``."""

from tcp_cnn.cnn import (
    Cnn,
    CnnConfig,
    CnnNet,
    NotFittedError,
    cross_fit_folds,
    downsample_patches,
    stage_specs,
    validation_mask,
)

__all__ = [
    "Cnn",
    "CnnConfig",
    "CnnNet",
    "NotFittedError",
    "cross_fit_folds",
    "downsample_patches",
    "stage_specs",
    "validation_mask",
]
