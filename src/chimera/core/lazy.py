"""PEP 562 lazy exports for package ``__init__`` modules.

A package lists its public names and the module each lives in; a name's module is imported on
first use, so importing one light submodule (a ``config``) does not pull in the heavy ones
(GTSAM, OpenCV, numba) that the package's other names need.

A public name may equal its submodule's name (``chimera.pgo.solve`` the function, in
``chimera/pgo/solve.py``). Importing a submodule binds it on the package, which would hide the
function; the package then keeps the function instead, as an eager ``from .solve import solve``
in the ``__init__`` would.
"""

from __future__ import annotations

import importlib
import sys
import types
from collections.abc import Callable
from typing import Any


class _LazyPackage(types.ModuleType):
    _lazy_exports: dict[str, str]

    def __setattr__(self, name: str, value: Any) -> None:
        exports = self.__dict__.get("_lazy_exports", {})
        if isinstance(value, types.ModuleType) and exports.get(name) == value.__name__:
            value = getattr(value, name)
        super().__setattr__(name, value)


def lazy_exports(
    package: str, exports: dict[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package`` whose public names map to their modules
    (absolute, or relative to ``package``)."""
    exports = {n: m if m.startswith("chimera.") else f"{package}.{m}" for n, m in exports.items()}
    pkg = sys.modules[package]
    pkg.__dict__["_lazy_exports"] = exports
    pkg.__class__ = _LazyPackage

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        setattr(pkg, name, value)  # later look-ups skip this function
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(pkg)) | set(exports))

    return __getattr__, __dir__
