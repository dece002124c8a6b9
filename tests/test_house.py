"""The house holds its limits (issue 26, "Done when"): in ``src/`` no module is longer than 700 lines, no
function longer than 80 lines, and none above ruff's cyclomatic complexity 15 (C901, ruff's mccabe). The
layer rules are tests/test_layers.py.

Each test lists every offender with its size, so a failure says what to split. The complexity is ruff's own
(the venv's ruff, next to this Python), run on its own settings rather than pyproject.toml's, so that neither
a raised ``max-complexity`` there nor a ``# noqa: C901`` in the code lifts the limit. Without ruff the
complexity test skips, except under ``CI=true`` (``.ci/run``, where ``make setup`` installs it): there it fails.
"""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"

MAX_MODULE_LINES = 700
MAX_FUNCTION_LINES = 80
MAX_COMPLEXITY = 15


def source_files() -> list[Path]:
    files = sorted(SRC.rglob("*.py"))
    assert files, f"no Python files under {SRC}"
    return files


def rel(path: Path) -> str:
    return path.relative_to(REPO).as_posix()


def function_lengths(path: Path) -> list[tuple[str, int, int]]:
    """``(qualified name, first line, lines)`` of every function and method in ``path``, nested ones too; a
    function's lines run from its first decorator to its last line, docstring included."""
    out = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                start = min([child.lineno, *(d.lineno for d in child.decorator_list)])
                out.append((prefix + child.name, child.lineno, child.end_lineno - start + 1))
                visit(child, f"{prefix}{child.name}.")
            elif isinstance(child, ast.ClassDef):
                visit(child, f"{prefix}{child.name}.")
            else:
                visit(child, prefix)

    visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)), "")
    return out


def test_no_module_over_700_lines():
    sizes = {rel(p): len(p.read_text(encoding="utf-8").splitlines()) for p in source_files()}
    over = sorted(((n, m) for m, n in sizes.items() if n > MAX_MODULE_LINES), reverse=True)
    if over:
        pytest.fail(
            f"{len(over)} module(s) in src/ over {MAX_MODULE_LINES} lines (split them by meaning):\n"
            + "\n".join(f"  {m}: {n} lines" for n, m in over),
            pytrace=False,
        )


def test_no_function_over_80_lines():
    over = sorted(
        (
            (n, f"{rel(p)}:{line} {name}")
            for p in source_files()
            for name, line, n in function_lengths(p)
            if n > MAX_FUNCTION_LINES
        ),
        reverse=True,
    )
    if over:
        pytest.fail(
            f"{len(over)} function(s) in src/ over {MAX_FUNCTION_LINES} lines:\n"
            + "\n".join(f"  {where}: {n} lines" for n, where in over),
            pytrace=False,
        )


def ruff_binary() -> Path:
    """The ruff installed beside this Python (the venv's, pinned by the test extra); skips or, under ``CI=true``,
    fails when there is none."""
    exe = Path(sys.executable).parent / ("ruff.exe" if os.name == "nt" else "ruff")
    if not exe.is_file():
        message = f"ruff is not installed beside {sys.executable} (make setup installs it, with the test extra)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true: {message}")
        pytest.skip(message)
    return exe


def test_no_function_above_complexity_15():
    cmd = [
        str(ruff_binary()),
        "check",
        "--isolated",
        "--select",
        "C901",
        "--config",
        f"lint.mccabe.max-complexity = {MAX_COMPLEXITY}",
        "--ignore-noqa",
        "--exit-zero",
        "--no-cache",
        "--output-format",
        "json",
        str(SRC),
    ]
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr}"
    over = []
    for finding in json.loads(done.stdout):
        assert finding["code"] == "C901", finding
        m = re.search(r"\((\d+) > \d+\)", finding["message"])
        where = f"{rel(Path(finding['filename']))}:{finding['location']['row']}"
        over.append((int(m.group(1)) if m else 0, f"{where} {finding['message']}"))
    over.sort(reverse=True)
    if over:
        pytest.fail(
            f"{len(over)} function(s) in src/ above complexity {MAX_COMPLEXITY} (ruff C901):\n"
            + "\n".join(f"  {what}" for _, what in over),
            pytrace=False,
        )
