"""The old import paths (:mod:`tcp.compat`): each names the very module that holds its code now."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from tcp.compat import MOVED


@pytest.mark.parametrize("old", sorted(MOVED))
def test_an_old_path_imports_the_current_module_itself(old):
    assert importlib.import_module(old) is importlib.import_module(MOVED[old])


def test_old_names_resolve_to_the_same_objects_in_a_fresh_interpreter():
    code = (
        "from tcp.errors import ConfigError; import tcp.core.errors as e; from tcp.predict import Predictor; "
        "from tcp.online.predict import Predictor as P; import tcp.serving, tcp.online.serving as s; "
        "assert ConfigError is e.ConfigError and Predictor is P and tcp.serving is s; print('same')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "same"


def test_a_name_not_in_the_table_is_not_found():
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("tcp.predictt")
    assert "tcp.experiments" not in MOVED
