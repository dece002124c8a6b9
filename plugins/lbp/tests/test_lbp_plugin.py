"""The LBP plugin's own tests: tcp's plugin kit (``tcp.testing.check_stage``) on its stage, then
known-answer tests, all through the registry like any other stage (``pip install -e plugins/lbp``).

``make test`` reaches this file through ``testpaths`` in tcp's pyproject.toml.
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

pytest.importorskip("tcp_lbp", reason="the LBP plugin is not installed: pip install -e plugins/lbp")

from tcp import testing
from tcp.core import plugins
from tcp.testing.inputs import make_patches

LBP_SCALES = [(8, 1), (16, 2), (24, 3)]


@pytest.fixture(scope="module")
def lbp_stage():
    found = [r for r in plugins.discover_stages() if r.spec.kind == "descriptor" and r.spec.name == "lbp"]
    assert found, "tcp_lbp imports, but no descriptor/lbp is registered: reinstall it (pip install -e plugins/lbp)"
    return found[0]


def build(stage, **overrides):
    return testing.stage_under_test(stage).make(**overrides)


def test_lbp_meets_the_descriptor_contract(lbp_stage):
    testing.check_stage(lbp_stage)


def test_lbp_with_other_options_meets_it_too(lbp_stage):
    testing.check_stage(lbp_stage, overrides={"method": "nri_uniform", "points": [8, 16], "radii": [1.0, 2.0]})


def test_lbp_is_registered_by_its_own_distribution(lbp_stage):
    assert lbp_stage.distribution == "tcp-lbp"
    assert lbp_stage.entry_point == "tcp_lbp.lbp:stage_specs"
    d = build(lbp_stage)
    assert d.dim == sum(p + 2 for p, _ in LBP_SCALES) == 54
    names = d.feature_names()
    assert names[0] == "lbp_p8_r1_u0" and names[9] == "lbp_p8_r1_nonuniform" and names[-1] == "lbp_p24_r3_nonuniform"


@pytest.mark.parametrize("value", [0, 1, 128, 255])
def test_lbp_of_a_constant_patch_is_all_in_the_all_ones_bin(lbp_stage, value):
    # every neighbour equals the centre (>=: bit set), so every pixel has the uniform pattern with P ones
    X = build(lbp_stage).transform(np.full((3, 40, 30), value, np.uint8))
    expected = np.concatenate([np.eye(p + 2)[p] for p, _ in LBP_SCALES])
    np.testing.assert_array_equal(X, np.broadcast_to(expected, X.shape))


def test_lbp_equals_a_direct_skimage_computation(lbp_stage):
    from skimage.feature import local_binary_pattern

    patches = make_patches(3, False)
    X = build(lbp_stage).transform(patches)
    for i, patch in enumerate(patches):
        blocks = []
        for p, r in LBP_SCALES:
            codes = local_binary_pattern(patch, p, r, method="uniform")[r:-r, r:-r]  # pixels whose circle is inside
            hist, _ = np.histogram(codes, bins=p + 2, range=(-0.5, p + 1.5))
            blocks.append(hist / codes.size)
        np.testing.assert_allclose(X[i], np.concatenate(blocks), rtol=0, atol=1e-15)
    # each scale's block is a distribution over its P + 2 codes
    starts = np.cumsum([0] + [p + 2 for p, _ in LBP_SCALES])
    for a, b in pairwise(starts):
        np.testing.assert_allclose(X[:, a:b].sum(axis=1), 1.0, rtol=0, atol=1e-12)


def test_lbp_uniform_is_rotation_invariant(lbp_stage):
    # 'uniform' is the rotation-invariant riu2 code; a 90-degree turn maps every circle onto itself
    patches = make_patches(2, False)
    d = build(lbp_stage)
    turned = np.ascontiguousarray(np.rot90(patches, axes=(1, 2)))
    np.testing.assert_array_equal(d.transform(turned), d.transform(patches))
    nri = build(lbp_stage, method="nri_uniform")  # the non-invariant code sees the turn
    assert not np.array_equal(nri.transform(turned), nri.transform(patches))


def test_lbp_options_reach_hydra(lbp_stage):
    from hydra import compose, initialize_config_dir

    from tcp.cli import conf_dir

    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("train", overrides=["descriptor=lbp", "descriptor.points=[8,16]", "descriptor.radii=[1,2]"])
    d = plugins.instantiate(cfg.descriptor)
    assert d.points == (8, 16) and d.radii == (1.0, 2.0) and d.dim == 28


def test_lbp_rejects_bad_options_and_small_patches(lbp_stage):
    with pytest.raises(ValueError, match=r"(?s)'default'.*allowed values: \['uniform', 'nri_uniform'\]"):
        build(lbp_stage, method="default")
    with pytest.raises(ValueError, match="same, non-zero length"):
        build(lbp_stage, radii=[1.0, 2.0])
    with pytest.raises(ValueError, match="radius R must be"):
        build(lbp_stage, radii=[1.0, 0.0, 3.0])
    with pytest.raises(ValueError, match=r"at least 7 x 7 pixels.*got shape \(2, 6, 30\)"):
        build(lbp_stage).transform(np.zeros((2, 6, 30), np.uint8))
