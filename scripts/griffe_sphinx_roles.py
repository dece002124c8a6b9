"""A Griffe extension of the documentation build (mkdocs.yml): Sphinx roles in tcp's docstrings become links.

tcp's numpydoc docstrings name other objects with Sphinx roles (``:class:`GatedModel```, ``:func:`~tcp.gp.lml.lml```,
``:mod:`tcp.core.io```), which mkdocstrings would print as they are. Once a package is loaded, this rewrites each
role into a mkdocstrings cross-reference to the object's entry in the API reference, found as Python would look the
name up from where the docstring stands (the object itself, its class, its module, then the full path), and into
plain code where the target is not on the site (another library, a private name): a link is made only to what the
reference renders, so ``mkdocs build --strict`` keeps failing on a reference that does not resolve. A leading ``~``
shows the last part of the name only, and ``title <name>`` the title, as in Sphinx.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(
    r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const):`(?P<short>~?)"
    r"(?:(?P<title>[^`<]+?)\s*<(?P<target>[^`>]+)>|(?P<name>[^`<>]+?)(?:\(\))?)`"
)


def _documented(obj: Any) -> bool:
    """Whether the API reference renders ``obj``: public all the way down, and not a re-exported alias."""
    return not obj.is_alias and not any(part.startswith("_") for part in obj.path.split("."))


class SphinxRoles(griffe.Extension):
    """Rewrite the Sphinx roles of every docstring of a loaded package (see the module docstring)."""

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        self.collection = loader.modules_collection
        for obj in self._objects(pkg):
            if obj.docstring is not None and ":`" in obj.docstring.value:
                obj.docstring.value = ROLE.sub(lambda m, obj=obj: self._reference(m, obj), obj.docstring.value)

    def _objects(self, obj: griffe.Object):
        yield obj
        for member in obj.members.values():
            if not member.is_alias:
                yield from self._objects(member)

    def _find(self, name: str, where: griffe.Object) -> Any | None:
        scopes = [where, where.parent, where.module] if where.parent is not None else [where, where.module]
        for scope in scopes:
            try:
                found = self.collection.get_member(f"{scope.path}.{name}")
            except (KeyError, ValueError, griffe.AliasResolutionError, griffe.CyclicAliasError):
                continue
            return found
        try:
            return self.collection.get_member(name)
        except (KeyError, ValueError, griffe.AliasResolutionError, griffe.CyclicAliasError):
            return None

    def _reference(self, m: re.Match[str], where: griffe.Object) -> str:
        name = (m["target"] or m["name"]).strip().lstrip(".")
        text = " ".join(m["title"].split()) if m["title"] else name.rsplit(".", 1)[-1] if m["short"] else name
        target = self._find(name, where)
        if target is not None and target.is_alias:
            try:
                target = target.final_target
            except (griffe.AliasResolutionError, griffe.CyclicAliasError):
                target = None
        if target is None or not _documented(target):
            return f"`{text}`"
        return f"[`{text}`][{target.path}]"
