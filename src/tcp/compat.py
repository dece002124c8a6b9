"""The old import paths, in one place.

tcp 0.x had loose modules at the top of the package (``tcp.errors``, ``tcp.io``, ``tcp.plugins``, ...) and
two compatibility shims (``tcp.predict``, ``tcp.serving``). They now live in packages (:mod:`tcp.core`,
:mod:`tcp.online`). Third-party plugins (``from tcp.errors import ConfigError``), scripts
(``from tcp.predict import Predictor``) and the code file of a pyfunc model logged before the move
(``from tcp.serving import TcpCostModel``) still import them: :data:`MOVED` maps each old path,
explicitly, to the module that holds it now, and :class:`MovedModules` makes ``import <old>`` return
that very module object (so ``tcp.errors.ConfigError is tcp.core.errors.ConfigError``).

Only the names in :data:`MOVED` are mapped; nothing read from a file adds to them. ``tcp/__init__``
installs the finder once.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
from types import ModuleType

MOVED: dict[str, str] = {
    "tcp.errors": "tcp.core.errors",
    "tcp.io": "tcp.core.io",
    "tcp.parallel": "tcp.core.parallel",
    "tcp.cachekey": "tcp.core.cachekey",
    "tcp.uri": "tcp.core.uri",
    "tcp.plugins": "tcp.core.plugins",
    "tcp.schema": "tcp.core.schema",
    "tcp.predict": "tcp.online.predict",
    "tcp.serving": "tcp.online.serving",
}


class MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """A finder for the names of :data:`MOVED` only: the module it loads is the current one itself."""

    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        return importlib.import_module(MOVED[spec.name])

    def exec_module(self, module: ModuleType) -> None:
        """Nothing to run: the current module was executed when it was imported under its own name."""


def install() -> None:
    """Put :class:`MovedModules` on ``sys.meta_path`` once (idempotent)."""
    if not any(isinstance(f, MovedModules) for f in sys.meta_path):
        sys.meta_path.append(MovedModules())
