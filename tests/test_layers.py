"""The house holds its layering (ARCHITECTURE.md, "Layers"; README, "Layout"): a module never depends on a
higher layer, there are no import circles, and a function-level import says why it is deferred.

A dependency is any of: an ``import`` or ``from ... import`` anywhere in a module (function bodies
included), the string argument of ``importlib.import_module``, and a ``_target_`` string (a config
dataclass's default in ``src/``, or a value in ``conf/``), which imports its module when instantiated.
"""

from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"

# Bottom to top; a module may depend on its own layer and the ones below it. Within a layer, packages
# depend on each other one way only (checked by the circle test).
LAYERS = (
    ("base", ("tcp", "tcp.compat", "tcp.core")),  # tcp.compat: the old import paths (tcp.errors, tcp.predict, ...)
    ("registry", ("tcp.core.plugins", "tcp.core.schema")),
    ("kernels", ("tcp.robot", "tcp.gp")),
    ("stages", ("tcp.stages",)),
    ("testing", ("tcp.testing",)),  # the plugin kit: checks stages against their kind's contract
    ("data", ("tcp.data",)),
    ("sim", ("tcp.sim",)),
    ("model", ("tcp.model",)),
    ("online", ("tcp.online",)),
    ("reporting", ("tcp.reporting",)),
    ("ros", ("tcp.ros",)),  # the ROS 1 node: the only importer of rospy
    ("top", ("tcp.experiment", "tcp.search", "tcp.cli")),  # tcp.search: studies that run experiments
)
RANK = {prefix: i for i, (_, prefixes) in enumerate(LAYERS) for prefix in prefixes}
LAYER_NAME = {i: name for i, (name, _) in enumerate(LAYERS)}


def module_files() -> dict[str, Path]:
    out = {}
    for p in sorted((SRC / "tcp").rglob("*.py")):
        parts = list(p.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = module_files()


def rank(module: str) -> int:
    """The layer of a module: that of its longest registered prefix."""
    best = None
    for prefix in RANK:
        if module == prefix or module.startswith(prefix + "."):
            if best is None or len(prefix) > len(best):
                best = prefix
    assert best is not None, f"{module} is in no layer of tests/test_layers.py LAYERS: place it"
    return RANK[best]


def target_module(dotted: str) -> str:
    """The tcp module a dotted name lives in (``tcp.gp.kernels.RbfKernel`` -> ``tcp.gp.kernels``)."""
    parts = dotted.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in MODULES:
            return ".".join(parts[:n])
    raise AssertionError(f"{dotted!r} names no module of src/tcp")


def _is_tcp(name: str | None) -> bool:
    return bool(name) and (name == "tcp" or name.startswith("tcp."))


def dependencies(module: str, path: Path) -> list[tuple[str, int, str, bool]]:
    """(module depended on, line, how, at function level) for every dependency of a source file on tcp."""
    tree = ast.parse(path.read_text(), str(path))
    top_level = {id(n) for n in tree.body}
    for n in tree.body:  # imports under a module-level if/try are module level too
        if isinstance(n, (ast.If, ast.Try)):
            top_level.update(id(c) for c in ast.walk(n) if isinstance(c, (ast.Import, ast.ImportFrom)))
    out = []
    for node in ast.walk(tree):
        nested = id(node) not in top_level
        if isinstance(node, ast.Import):
            out += [(target_module(a.name), node.lineno, "import", nested) for a in node.names if _is_tcp(a.name)]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}:{node.lineno}: relative import; tcp imports absolutely"
            if not _is_tcp(node.module):
                continue
            for a in node.names:  # `from tcp.online import predict` depends on the submodule itself
                sub = f"{node.module}.{a.name}"
                out.append((sub if sub in MODULES else target_module(node.module), node.lineno, "import", nested))
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name == "import_module" and node.args and isinstance(node.args[0], ast.Constant):
                if _is_tcp(node.args[0].value):
                    out.append((target_module(node.args[0].value), node.lineno, "import_module", True))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id == "_target_":
            if isinstance(node.value, ast.Constant) and _is_tcp(node.value.value):
                out.append((target_module(node.value.value), node.lineno, "_target_", False))
    return out


@functools.cache
def graph() -> dict[str, list[tuple[str, int, str, bool]]]:
    """Every module's :func:`dependencies`, parsed once, when a test first asks (not at collection, which every
    pytest-xdist worker repeats)."""
    return {m: dependencies(m, p) for m, p in MODULES.items()}


def test_every_module_is_in_a_layer():
    for m in MODULES:
        rank(m)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_depends_on_a_higher_layer(module):
    mine = rank(module)
    upward = [
        f"line {line}: {how} {dep} ({LAYER_NAME[rank(dep)]})"
        for dep, line, how, _ in graph()[module]
        if rank(dep) > mine
    ]
    assert not upward, f"{module} ({LAYER_NAME[mine]}) depends on a higher layer: " + "; ".join(upward)


def test_there_are_no_import_circles():
    edges = {m: sorted({d for d, *_ in deps if d != m}) for m, deps in graph().items()}
    # a package's __init__ re-exporting its submodules is not a circle with them: `tcp.model` -> `tcp.model.gated`
    # and `tcp.model.gated` reached through `tcp.model` would be; edges into a package mean its __init__
    index, low, stack, on, circles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    assert not circles, f"import circles: {circles}"


DEFERRED = re.compile(r"#.*\bdeferred\b")


def import_block(lines: list[str], line: int) -> list[str]:
    """The import at ``line`` (1-based) and the imports and comments right above it: a ``# deferred``
    comment may head a block of imports deferred for the same reason."""
    i = line - 1
    block = [lines[i]]
    while i > 0 and lines[i - 1].strip().startswith(("#", "from ", "import ")):
        i -= 1
        block.append(lines[i])
    return block


def test_a_function_level_import_says_why_it_is_deferred():
    """A function-level import of tcp is there to defer a heavy library (torch, MLflow, matplotlib, the
    simulator's OpenCV and SciPy), never to hide a dependency: it says so in a ``# deferred: ...`` comment
    on its line or the line above."""
    bad = []
    for m, deps in graph().items():
        lines = MODULES[m].read_text().splitlines()
        for dep, line, how, nested in deps:
            if nested and how == "import" and not DEFERRED.search("\n".join(import_block(lines, line))):
                bad.append(f"{MODULES[m].relative_to(REPO)}:{line} imports {dep}")
    assert not bad, "function-level imports without a '# deferred: <why>' comment:\n" + "\n".join(bad)


def conf_targets():
    for p in sorted((REPO / "conf").rglob("*.yaml")):

        def walk(node):
            if isinstance(node, dict):
                for k, v in node.items():
                    if k == "_target_":
                        yield v
                    else:
                        yield from walk(v)
            elif isinstance(node, list):
                for v in node:
                    yield from walk(v)

        for doc in yaml.safe_load_all(p.read_text()):
            for t in walk(doc):
                yield p.relative_to(REPO), t


def test_conf_targets_name_live_code():
    """``conf/`` is composed by the top layer, so a target there may name any layer, but it must name
    code that exists: a module moved without its config would fail only when the option is chosen."""
    import importlib

    found = list(conf_targets())
    assert found, "expected the Hydra callback's _target_ in conf/hydra/"
    for where, t in found:
        module, _, attr = str(t).rpartition(".")
        assert hasattr(importlib.import_module(module), attr), f"{where}: _target_ {t} names nothing"


def test_the_rule_catches_an_upward_import(tmp_path):
    """The checks above can fail: a data module importing the simulator inside a function is reported."""
    p = tmp_path / "bad.py"
    p.write_text("def f():\n    from tcp.sim.source import sim_config\n    return sim_config\n")
    deps = dependencies("tcp.data.bad", p)
    assert deps == [("tcp.sim.source", 2, "import", True)]
    assert rank("tcp.sim.source") > rank("tcp.data.bad")
    p.write_text(
        "import importlib\nX = importlib.import_module('tcp.reporting.tracking')\n"
        "class C:\n    _target_: str = 'tcp.online.predict.Predictor'\n"
    )
    assert {d for d, *_ in dependencies("tcp.gp.bad", p)} == {"tcp.reporting.tracking", "tcp.online.predict"}
