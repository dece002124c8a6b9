"""The stage contract suite: tcp's plugin kit (:mod:`tcp.testing`) over every registered stage.

Every stage that ``tcp.core.plugins.discover_stages()`` finds — built in or from any installed plugin
distribution — is built from its *default* config and checked against its kind's contract, one test per
check of :func:`tcp.testing.stage_checks`: shapes, dtypes, determinism, picklability, the fitted-state
round trip and the errors bad input raises. The checks live in the kit, so that a plugin's own tests run
exactly these (``plugins/lbp/tests``, ``plugins/cnn/tests``). A new plugin is covered by installing it and
running ``pytest tests/test_stage_contract.py``; select one stage with ``-k lbp``.
"""

from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from tcp import testing
from tcp.core import plugins
from tcp.stages import KINDS

STAGES = plugins.discover_stages()


def of_kind(kind):
    return [r for r in STAGES if r.spec.kind == kind]


def stage_id(r):
    return f"{r.group}/{r.spec.name}"


CHECKS = [(r, name, check) for r in STAGES for name, check in testing.stage_checks(r)]


def test_every_kind_has_a_registered_stage():
    assert {r.spec.kind for r in STAGES} == set(KINDS)


@pytest.mark.parametrize("check", [c for _, _, c in CHECKS], ids=[f"{stage_id(r)}-{name}" for r, name, _ in CHECKS])
def test_stage_meets_its_contract(check):
    check()


@pytest.mark.parametrize("roi_stage", of_kind("roi"), ids=stage_id)
@pytest.mark.parametrize("descriptor_stage", of_kind("descriptor"), ids=stage_id)
def test_roi_patches_feed_every_descriptor(roi_stage, descriptor_stage):
    roi, descriptor = testing.stage_under_test(roi_stage), testing.stage_under_test(descriptor_stage)
    takes_colour = "colour" in roi_stage.spec.config.__dataclass_fields__
    if not testing.check_roi_feeds_descriptor(roi.make, descriptor.make, takes_colour):
        pytest.skip(f"{stage_id(roi_stage)} cannot give the patches {stage_id(descriptor_stage)} wants")


@pytest.mark.parametrize("kernel", of_kind("kernel"), ids=stage_id)
@pytest.mark.parametrize(
    "stage", [r for r in of_kind("regressor") if "kernel" in r.spec.config.__dataclass_fields__], ids=stage_id
)
def test_regressor_takes_every_kernel(stage, kernel):
    def make():
        cfg = OmegaConf.structured(stage.spec.config)
        cfg.kernel = OmegaConf.structured(kernel.spec.config)
        return plugins.instantiate(cfg)

    testing.check_regressor_takes_kernel(make, kernel.spec.config._target_.rsplit(".", 1)[1])


def test_a_failed_check_names_the_stage_and_the_check():
    sfta = next(r for r in of_kind("descriptor") if r.spec.name == "sfta")
    checks = dict(testing.stage_checks(sfta))
    checks["is_deterministic"]()  # passes
    broken = testing.stage_under_test(sfta)

    def make(**overrides):
        d = broken.make(**overrides)
        d.transform = lambda patches: patches  # the wrong dtype and shape
        return d

    failing = testing.StageUnderTest(broken.kind, broken.label, make, broken.registered)
    named = dict(testing.stage_checks(failing))
    with pytest.raises(AssertionError, match=r"^stage descriptor/sfta \(dist tcp\): transform_shape_dtype: "):
        named["transform_shape_dtype"]()
    with pytest.raises(AssertionError, match=r"^stage descriptor/sfta \(dist tcp\): is_picklable: "):
        named["is_picklable"]()  # a lambda on the instance does not pickle
