"""The README's "Adding a stage" example is a stage that meets its contract: its code, taken from the README as
written, passes the plugin kit (:func:`tcp.testing.check_stage`), and the kit refuses it once a check is broken."""

from __future__ import annotations

import re
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from tcp.testing import check_stage

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture
def example(monkeypatch):
    code = re.search(r"```python\n# my_pkg/texture.py\n(.*?)```", README.read_text(), re.S)
    assert code, "README.md lost its '# my_pkg/texture.py' example"
    package, module = types.ModuleType("my_pkg"), types.ModuleType("my_pkg.texture")
    package.texture = module
    monkeypatch.setitem(sys.modules, "my_pkg", package)  # pickling imports the example's module by name
    monkeypatch.setitem(sys.modules, "my_pkg.texture", module)
    exec(compile(code.group(1), "README.md: my_pkg/texture.py", "exec"), module.__dict__)
    return module


def test_the_readme_example_meets_the_descriptor_contract(example):
    check_stage(example.MeanGray(), kind="descriptor")
    check_stage(example.MeanGray(scale=2.0), kind="descriptor")
    X = example.MeanGray(scale=2.0).transform(np.array([[[0, 2], [4, 6]]], np.uint8))
    np.testing.assert_allclose(X, [[6.0]])


def test_the_kit_refuses_the_example_with_a_check_broken(example):
    broken = example.MeanGray()
    broken.dim = 2  # it says two features, transform gives one
    with pytest.raises(AssertionError, match=r"stage descriptor/MeanGray .*: \w+"):
        check_stage(broken, kind="descriptor")
