"""tcp.core.contracts: each cross-module contract is defined once, and its readers and writers use that one."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import numpy as np
import pytest

from tcp.core import contracts

SRC = Path(__file__).resolve().parents[1] / "src" / "tcp"


def test_combine_rois_concat_is_left_then_right_and_max_is_per_feature():
    X = np.arange(12.0).reshape(2, 2, 3)  # 2 frames, left and right ROI, 3 features
    assert np.array_equal(contracts.combine_rois(X, "concat"), [[0, 1, 2, 3, 4, 5], [6, 7, 8, 9, 10, 11]])
    assert np.array_equal(contracts.combine_rois(X, "max"), [[3, 4, 5], [9, 10, 11]])
    assert contracts.combine_rois(np.zeros((0, 2, 3)), "concat").shape == (0, 6)
    assert [contracts.combined_width(3, how) for how in contracts.COMBINES] == [3, 6, 3]
    with pytest.raises(ValueError, match="pairing.combine='none'"):
        contracts.combine_rois(X, "none")


def test_run_ids_and_objective_and_intervals():
    assert contracts.is_run_id("0123456789abcdef0123456789abcdef")
    assert not contracts.is_run_id("0123456789abcdef0123456789abcdeF") and not contracts.is_run_id("a" * 33)
    assert contracts.objective_key(True) == "tnud.all.rmse" and contracts.objective_key(False) == "pooled.all.rmse"
    assert contracts.INTERVAL_DEFAULTS.as_dict() == {"block_length": 10.0, "replicates": 2000, "seed": 0, "level": 0.95}


def test_split_text_and_the_primary_comparison():
    assert contracts.split_text({"kind": "random"}, 1) == "split=random, one split"
    assert contracts.split_text({"kind": "random", "repeats": 2}, 10) == "split=random, 5 folds x 2 repeats"
    assert contracts.split_text({"kind": "by_run", "folds": "all"}, 16) == "split=by_run, leave one run out"
    assert contracts.split_text({"kind": "blocked", "buffer_m": 2.5}, 5) == "split=blocked, 5 folds, buffer 2.5 m"
    assert contracts.is_primary("blocked", True)
    assert not contracts.is_primary("blocked", False) and not contracts.is_primary("random", True)
    assert not contracts.is_primary(None, True)


@functools.cache
def _definitions() -> dict[str, frozenset[str]]:
    """Each module of src/tcp (relative path) and the names it defines: a function or class, or a module-level
    assignment of a value that is not the contracts module's (``REQUIRED_META = contracts.REQUIRED_META`` only
    passes it on). Parsed once for all the contracts."""
    out = {}
    for path in sorted(SRC.rglob("*.py")):
        names: set[str] = set()
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
                names.add(node.name)
            elif isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                if "contracts." not in ast.unparse(node.value):
                    names.update(t.id for t in targets if isinstance(t, ast.Name))
        out[str(path.relative_to(SRC))] = frozenset(names)
    return out


def _defined(name: str) -> list[str]:
    """The modules of src/tcp that define ``name`` (:func:`_definitions`)."""
    return [module for module, names in _definitions().items() if name in names]


@pytest.mark.parametrize(
    "name",
    [
        "split_text",
        "is_primary",
        "combine_rois",
        "objective_key",
        "PREDICTION_COLUMNS",
        "INTERVAL_DEFAULTS",
        "RUN_ID",
        "REQUIRED_META",
        "COMBINES",
    ],
)
def test_each_contract_has_one_definition(name):
    assert _defined(name) == [str(Path("core") / "contracts.py")]


def test_the_literals_of_the_contracts_are_spelled_only_there():
    literals = ("[0-9a-f]{32}", '"none", "concat", "max"', '"pooled_std_y"', "replicates=2000", "level=0.95")
    for path in sorted(SRC.rglob("*.py")):
        if path.name == "contracts.py":
            continue
        text = path.read_text()
        for lit in literals:
            assert lit not in text, f"{path.relative_to(SRC)} spells {lit!r}: import it from tcp.core.contracts"
