"""The worked example of docs/plugins.md ("A worked example: a tiny descriptor and its test") is a stage that
meets its contract: its code, taken from the page as written, passes the plugin kit
(:func:`tcp.testing.check_stage`) with its known answer, and the kit refuses it once a check is broken.
(tests/test_docs.py runs the page's own test of the example too, through tcp's registry.)"""

from __future__ import annotations

import re
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from tcp.testing import check_stage

PAGE = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"
HEADER = "# src/tcp_mean_gray/stage.py"


@pytest.fixture
def example(monkeypatch):
    code = re.search(r"```python\n" + re.escape(HEADER) + r"\n(.*?)```", PAGE.read_text(), re.S)
    assert code, f"docs/plugins.md lost its '{HEADER}' example"
    package, module = types.ModuleType("tcp_mean_gray"), types.ModuleType("tcp_mean_gray.stage")
    package.stage = module
    monkeypatch.setitem(sys.modules, "tcp_mean_gray", package)  # pickling imports the example's module by name
    monkeypatch.setitem(sys.modules, "tcp_mean_gray.stage", module)
    exec(compile(code.group(1), "docs/plugins.md: tcp_mean_gray/stage.py", "exec"), module.__dict__)
    return module


def test_the_documented_example_meets_the_descriptor_contract(example):
    check_stage(example.MeanGray(), kind="descriptor")
    check_stage(example.MeanGray(scale=2.0), kind="descriptor")
    X = example.MeanGray(scale=2.0).transform(np.array([[[0, 2], [4, 6]]], np.uint8))
    np.testing.assert_allclose(X, [[6.0, 2.0 * np.sqrt(5.0)]])


def test_the_kit_refuses_the_example_with_a_check_broken(example):
    broken = example.MeanGray()
    broken.dim = 3  # it says three features, transform gives two
    with pytest.raises(AssertionError, match=r"stage descriptor/MeanGray .*: \w+"):
        check_stage(broken, kind="descriptor")
