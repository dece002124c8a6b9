"""tcp's plugin kit: check a stage against the contract of its kind, as tcp's own stages are checked.

Like scikit-learn's ``check_estimator``: a plugin author's test calls :func:`check_stage` on their stage
(its ``StageSpec``, its registration, or a built stage) and gets an ``AssertionError`` naming the stage and
the check that failed, or nothing. The checks are those ``tests/test_stage_contract.py`` runs over every
registered stage: shapes, dtypes, determinism, picklability, the fitted-state round trip (trainable
descriptors, regressors, kernels) and the errors bad input raises. pytest is not needed::

    from tcp_mine import stage_specs
    from tcp.testing import check_stage

    def test_my_descriptor_meets_the_contract():
        check_stage(stage_specs()[0])

:func:`stage_checks` lists the checks one by one (for one test per check with ``pytest.mark.parametrize``).
A kind's checks are named by its :class:`tcp.core.plugins.KindSpec` (``check``), so a new stage kind brings
its own. The inputs the checks use are in :mod:`tcp.testing.inputs`.
"""

from __future__ import annotations

from tcp.testing.checks import Check, StageUnderTest, check_stage, plain, raises, stage_checks, stage_under_test
from tcp.testing.stages import (
    check_prediction,
    check_regressor_takes_kernel,
    check_roi_feeds_descriptor,
    descriptor_checks,
    fitted_descriptor,
    kernel_checks,
    motion_checks,
    regressor_checks,
    roi_checks,
    tnud_checks,
)

__all__ = [
    "Check",
    "StageUnderTest",
    "check_prediction",
    "check_regressor_takes_kernel",
    "check_roi_feeds_descriptor",
    "check_stage",
    "descriptor_checks",
    "fitted_descriptor",
    "kernel_checks",
    "motion_checks",
    "plain",
    "raises",
    "regressor_checks",
    "roi_checks",
    "stage_checks",
    "stage_under_test",
    "tnud_checks",
]
