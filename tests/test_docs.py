"""The documentation cannot drift from the code (docs/, README.md, mkdocs.yml).

Every ``python`` block of a page runs here, or is checked line by line against the repository file it
quotes; every relative link and anchor resolves; every ``tcp.`` name in backticks names a module, a name
defined in one, or a string the code writes (an MLflow tag, an entry-point group); the API reference has a
``:::`` directive for every module of ``src/tcp``; every page is in the site's navigation and in the README's
map. None of this needs MkDocs: ``make docs`` (``mkdocs build --strict``, a step of ``.ci/run``) renders the
site and checks the docstrings and the API pages' cross-references; these tests are the part a contributor's
``make test-fast`` catches in seconds.

How a page's ``python`` blocks are read (docs/testing.md, "The documentation's own tests"):

* a block whose first line is ``# <path>.py`` with ``<path>`` a file of this repository (optionally followed
  by a note in parentheses) is an excerpt: its lines, comments and ``...`` lines aside, must appear in that
  file in the same order;
* a block whose first line is ``# <path>.py`` naming no file here is a file of the page's example project:
  it is written under a temporary folder (its ``src/`` on ``sys.path``), and a ``test_*.py`` file's test
  functions are called, as pytest would;
* a ``toml`` block headed ``# pyproject.toml of <distribution>`` installs the example project's entry points
  (a ``<distribution>.dist-info`` beside its ``src/`` code, what ``pip install -e .`` leaves for
  ``importlib.metadata``), so its tests reach it through tcp's registry;
* every other block is a script: the page's scripts run in order, in one namespace, from the repository root.
"""

from __future__ import annotations

import ast
import importlib.util
import io
import re
import sys
import tokenize
import tomllib
import unicodedata
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
README = REPO / "README.md"
SRC = REPO / "src"
PAGES = sorted(DOCS.rglob("*.md"))
TEXT_PAGES = [p for p in PAGES if p.parent == DOCS]  # the written pages (docs/api/ holds the reference)
README_MAX_LINES = 250
# the README's first lines, kept as they were before the documentation site (issue 29)
README_HEAD = [
    "# tcp — traversability cost prediction",
    "",
    "```bash",
    "make run    # set up .venv (CPU torch), simulate the default robot runs once (cached), run the thesis experiment",
    "make test   # the test suite (what CI runs)",
    "```",
]

FENCE = re.compile(r"^(?P<indent> *)```(?P<info>[^\n`]*)\n(?P<body>.*?)^(?P=indent)```[ \t]*$", re.M | re.S)
HEADER = re.compile(r"^# (?P<path>[\w./-]+\.\w+)(?: \(.*\))?$")
DISTRIBUTION = re.compile(r"^# pyproject\.toml of (?P<dist>[\w.-]+)\b")
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\((?P<target>[^)\s]+)(?:\s+\"[^\"]*\")?\)")
DOTTED = re.compile(r"`[^`]+`")
NAME = re.compile(r"\b(?:tcp|hydra_plugins)(?:\.[A-Za-z_]\w*)+")


def rel(path: Path) -> str:
    return str(path.relative_to(REPO))


def blocks(text: str, language: str | None = None) -> list[tuple[str, str]]:
    """The fenced blocks of a page: (info string, body), in order; only ``language``'s when given."""
    out = []
    for m in FENCE.finditer(text):
        info, body = m["info"].strip(), m["body"]
        if m["indent"]:
            body = "\n".join(line[len(m["indent"]) :] for line in body.splitlines()) + "\n"
        if language is None or info.split(" ")[0] == language:
            out.append((info, body))
    return out


def prose(text: str) -> str:
    """The page without its fenced blocks (links and names in code blocks are not the page's own)."""
    return FENCE.sub("", text)


# -- the navigation and the README's map -------------------------------------------------------------------------


def nav_pages() -> list[str]:
    config = yaml.safe_load((REPO / "mkdocs.yml").read_text())
    found: list[str] = []

    def walk(node):
        if isinstance(node, str):
            found.append(node)
        elif isinstance(node, list):
            for item in node:
                walk(item)
        elif isinstance(node, dict):
            for value in node.values():
                walk(value)

    walk(config["nav"])
    return found


def test_every_page_is_in_the_navigation_once():
    nav = nav_pages()
    assert len(nav) == len(set(nav)), f"mkdocs.yml's nav lists a page twice: {sorted(nav)}"
    assert sorted(nav) == sorted(str(p.relative_to(DOCS)) for p in PAGES)


def test_the_readme_fits_and_begins_with_the_two_commands():
    lines = README.read_text().splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines (at most {README_MAX_LINES})"
    assert lines[: len(README_HEAD)] == README_HEAD


def test_the_readme_maps_every_page_and_says_how_to_build_the_site():
    text = README.read_text()
    linked = {m["target"].split("#")[0] for m in LINK.finditer(prose(text))}
    missing = [rel(p) for p in TEXT_PAGES if rel(p) not in linked]
    assert not missing, f"README.md's documentation map lacks {missing}"
    assert "docs/api/index.md" in linked
    assert "make docs" in text and "make docs-serve" in text


# -- links -------------------------------------------------------------------------------------------------------


def slug(heading: str) -> str:
    """The anchor MkDocs (Python-Markdown's toc) gives a heading: markup dropped, ASCII, lower case, hyphens."""
    text = re.sub(r"`([^`]*)`", r"\1", heading)
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    text = re.sub(r"[*_]{1,2}([^*_]+)[*_]{1,2}", r"\1", text)
    text = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode("ascii")
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def anchors(page: Path) -> set[str]:
    """Every heading's anchor (a repeated heading gets ``_1``, ``_2``, ... as toc gives it) and explicit ids."""
    text = prose(page.read_text())
    seen: dict[str, int] = {}
    out = set()
    for m in re.finditer(r"^#{1,6} +(.+?) *#*$", text, re.M):
        s = slug(m[1])
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}_{n}")
    out |= set(re.findall(r"\{#([\w-]+)\}", text))
    return out


@pytest.mark.parametrize("page", [README, *PAGES], ids=rel)
def test_every_relative_link_and_anchor_resolves(page):
    broken = []
    for m in LINK.finditer(prose(page.read_text())):
        target = m["target"]
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        if not file.exists():
            broken.append(f"{target}: no such file")
        elif page != README and DOCS not in file.parents:
            broken.append(f"{target}: outside docs/ (MkDocs cannot link it; name the file in backticks)")
        elif anchor and file.suffix == ".md" and anchor not in anchors(file):
            broken.append(f"{target}: no heading with the anchor #{anchor} in {rel(file)}")
    assert not broken, f"{rel(page)}: " + "; ".join(broken)


# -- names of the code -------------------------------------------------------------------------------------------


class Index:
    """What each module of src/ defines, read from its syntax tree (nothing is imported)."""

    def __init__(self):
        self.modules: dict[str, Path] = {}
        for file in sorted(SRC.rglob("*.py")):
            parts = list(file.relative_to(SRC).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            self.modules[".".join(parts)] = file
        compat = ast.parse((SRC / "tcp" / "compat.py").read_text())
        self.moved: dict[str, str] = next(
            ast.literal_eval(node.value)
            for node in compat.body
            if isinstance(node, ast.AnnAssign) and getattr(node.target, "id", "") == "MOVED"
        )
        self.strings = (
            "\n".join(f.read_text() for f in sorted(SRC.rglob("*.py"))) + (REPO / "pyproject.toml").read_text()
        )
        self._trees: dict[str, ast.Module] = {}

    def tree(self, module: str) -> ast.Module:
        if module not in self._trees:
            self._trees[module] = ast.parse(self.modules[module].read_text())
        return self._trees[module]

    @staticmethod
    def defined(body) -> dict[str, ast.AST | None]:
        names: dict[str, ast.AST | None] = {}
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names[node.name] = node
            elif isinstance(node, ast.Assign):
                for target in node.targets:
                    for n in ast.walk(target):
                        if isinstance(n, ast.Name):
                            names[n.id] = None
            elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                names[node.target.id] = None
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                for alias in node.names:
                    names[(alias.asname or alias.name).split(".")[0]] = None
            elif isinstance(node, (ast.If, ast.Try)):
                names.update(Index.defined(node.body))
        return names

    def resolves(self, name: str) -> bool:
        for old, new in self.moved.items():
            if name == old or name.startswith(old + "."):
                name = new + name[len(old) :]
        parts = name.split(".")
        for cut in range(len(parts), 0, -1):
            module = ".".join(parts[:cut])
            if module in self.modules:
                return self.member(module, parts[cut:])
        return False

    def member(self, module: str, rest: list[str]) -> bool:
        if not rest:
            return True
        names = self.defined(self.tree(module).body)
        if rest[0] not in names:
            return False
        node = names[rest[0]]
        if len(rest) == 1 or not isinstance(node, ast.ClassDef):
            return True  # an attribute of an instance, an imported object: not followed further
        members = self.defined(node.body)
        for fn in node.body:  # attributes the constructor sets (self.dim = ...)
            if isinstance(fn, ast.FunctionDef) and fn.name == "__init__":
                for n in ast.walk(fn):
                    if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "self":
                        members[n.attr] = None
        return rest[1] in members

    def written_by_the_code(self, name: str) -> bool:
        """A string the code writes (an MLflow tag ``tcp.slurm_state``, an entry-point group ``tcp.data_sources``)."""
        return re.search(r"[\"']" + re.escape(name) + r"\b", self.strings) is not None


@pytest.fixture(scope="module")
def index():
    return Index()


@pytest.mark.parametrize("page", [README, *TEXT_PAGES], ids=rel)
def test_every_tcp_name_in_backticks_exists(page, index):
    text = page.read_text()
    names = {n.rstrip(".") for code in DOTTED.findall(prose(text)) for n in NAME.findall(code)}
    unknown = sorted(n for n in names if not index.resolves(n) and not index.written_by_the_code(n))
    assert not unknown, f"{rel(page)} names what src/ neither defines nor writes: {unknown}"


REPO_PATH = re.compile(r"^(?:src|tests|benchmarks|scripts|conf|plugins|docs|\.ci)/[\w./-]*$")


@pytest.mark.parametrize("page", [README, *TEXT_PAGES], ids=rel)
def test_every_repository_path_in_backticks_exists(page):
    """``tests/test_pairing.py``, ``scripts/slurm_cluster.py``, ``conf/hydra/launcher/submitit_slurm.yaml``: files
    the pages send the reader to (a ``::test`` suffix names a test in the file; ``<kind>`` is a placeholder)."""
    paths = {code.strip("`").split("::")[0] for code in DOTTED.findall(prose(page.read_text()))}
    missing = sorted(p for p in paths if REPO_PATH.match(p) and not (REPO / p).exists())
    assert not missing, f"{rel(page)} names files the repository does not have: {missing}"


def test_the_api_reference_has_every_module(index):
    directives = {
        m[1]: page
        for page in (DOCS / "api").glob("*.md")
        for m in re.finditer(r"^::: +([\w.]+)", page.read_text(), re.M)
    }
    public = {
        m
        for m, file in index.modules.items()
        if file.name != "__main__.py" and not any(p.startswith("_") for p in m.split("."))
    }
    assert sorted(public - set(directives)) == [], "modules without a ':::' directive in docs/api/"
    assert sorted(set(directives) - set(index.modules)) == [], "':::' directives naming no module of src/"


# -- the examples ------------------------------------------------------------------------------------------------


def normalised(line: str, language: str = "python") -> str:
    """A line for the excerpt comparison: stripped, its trailing comment dropped."""
    code = line.strip()
    if language != "python":
        return code.split(" #")[0].rstrip()
    try:
        for token in tokenize.generate_tokens(io.StringIO(code).readline):
            if token.type == tokenize.COMMENT:
                return code[: token.start[1]].rstrip()
    except (tokenize.TokenError, SyntaxError):  # an unclosed bracket or string: the line has no comment we can tell
        pass
    return code


def check_excerpt(page: Path, path: str, body: str, language: str = "python") -> None:
    source = [normalised(line, language) for line in (REPO / path).read_text().splitlines()]
    at = 0
    for line in body.splitlines()[1:]:
        code = normalised(line, language)
        if not code or code.startswith("#") or code.startswith("..."):
            continue
        try:
            at = source.index(code, at) + 1
        except ValueError:
            pytest.fail(
                f"{rel(page)}: the excerpt of {path} has a line that file does not have (in this order): {code!r}"
            )


@pytest.mark.parametrize("page", TEXT_PAGES, ids=rel)
def test_quoted_configuration_files_match_the_repository(page):
    """A ``toml`` or ``yaml`` block headed ``# <path>`` of a file here quotes that file (the plugin's pyproject.toml)."""
    for language in ("toml", "yaml"):
        for _, body in blocks(page.read_text(), language):
            m = HEADER.match(body.splitlines()[0]) if body.strip() else None
            if m and (REPO / m["path"]).is_file():
                check_excerpt(page, m["path"], body, language)


def examples(page: Path) -> list[tuple[str | None, str]]:
    """The page's python blocks as (file path or None for a script, body)."""
    out = []
    for _, body in blocks(page.read_text(), "python"):
        m = HEADER.match(body.splitlines()[0]) if body.strip() else None
        out.append((m["path"] if m else None, body))
    return out


PAGES_WITH_EXAMPLES = [p for p in TEXT_PAGES if examples(p)]


def test_the_pages_hold_examples_that_run():
    """The pages this file runs (a page that loses its examples shows here, not as a test that silently vanished)."""
    assert {p.name for p in PAGES_WITH_EXAMPLES} >= {"method.md", "plugins.md", "prediction.md"}


def install_entry_points(root: Path, dist: str, pyproject: dict) -> None:
    """The dist-info folder an editable install writes: enough for ``importlib.metadata.entry_points``."""
    groups = pyproject.get("project", {}).get("entry-points", {})
    info = root / f"{dist.replace('-', '_')}-0.0.dist-info"
    info.mkdir(parents=True, exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.0\n")
    lines = [
        f"[{group}]\n" + "".join(f"{name} = {value}\n" for name, value in eps.items()) for group, eps in groups.items()
    ]
    (info / "entry_points.txt").write_text("\n".join(lines))


@pytest.mark.parametrize("page", PAGES_WITH_EXAMPLES, ids=rel)
def test_the_python_examples_run(page, tmp_path, monkeypatch):
    project = tmp_path / "project"
    files, scripts = [], []
    for path, body in examples(page):
        if path is None:
            scripts.append(body)
        elif (REPO / path).is_file():
            check_excerpt(page, path, body)
        else:
            file = project / path
            file.parent.mkdir(parents=True, exist_ok=True)
            file.write_text(body)
            files.append(file)
    for _, body in blocks(page.read_text(), "toml"):
        m = DISTRIBUTION.match(body)
        if m:
            install_entry_points(project / "src", m["dist"], tomllib.loads(body))
    for root in (project / "src", project):
        if root.is_dir():
            monkeypatch.syspath_prepend(str(root))
    before = set(sys.modules)
    monkeypatch.chdir(REPO)
    try:
        for file in (f for f in files if f.name.startswith("test_")):
            spec = importlib.util.spec_from_file_location(file.stem, file)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            for name, fn in vars(module).items():
                if name.startswith("test_") and callable(fn):
                    fn()
        namespace: dict = {"__name__": "__docs__"}
        for i, body in enumerate(scripts):
            exec(compile(body, f"{rel(page)}: python block {i + 1}", "exec"), namespace)
    finally:
        for name in set(sys.modules) - before:
            file = getattr(sys.modules[name], "__file__", None) or ""
            if file.startswith(str(tmp_path)):
                del sys.modules[name]
