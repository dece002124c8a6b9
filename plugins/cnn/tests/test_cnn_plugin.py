"""The CNN plugin's contract tests: tcp's plugin kit (``tcp.testing.check_stage``) on its trainable
descriptor, with one network and cross-fitted (the two paths of ``fit_transform_training`` and of the state
it saves). Its other tests, which need tcp's own test helpers, are tcp's ``tests/test_cnn.py``.

``make test`` reaches this file through ``testpaths`` in tcp's pyproject.toml.
"""

from __future__ import annotations

import pytest

pytest.importorskip("tcp_cnn", reason="the CNN plugin is not installed: pip install -e plugins/cnn")

from tcp import testing
from tcp.core import plugins


@pytest.fixture(scope="module")
def cnn_stage():
    found = [r for r in plugins.discover_stages() if r.spec.kind == "descriptor" and r.spec.name == "cnn"]
    assert found, "tcp_cnn imports, but no descriptor/cnn is registered: reinstall it (pip install -e plugins/cnn)"
    return found[0]


def test_cnn_is_a_registered_trainable_descriptor(cnn_stage):
    assert cnn_stage.distribution == "tcp-cnn" and cnn_stage.entry_point == "tcp_cnn.cnn:stage_specs"
    assert testing.stage_under_test(cnn_stage).make().trainable is True


@pytest.mark.parametrize(
    "overrides",
    [{}, {"cross_fit": 2}, {"colour": True, "loss": "gaussian_nll"}],
    ids=["one_network", "cross_fit", "colour_nll"],
)
def test_cnn_meets_the_descriptor_contract(cnn_stage, overrides):
    testing.check_stage(cnn_stage, overrides={"max_epochs": 3, **overrides})
