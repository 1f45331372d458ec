"""Lazy package namespaces (PEP 562): a package's public names load on first use, so importing
one light module (a stage's ``config.py``) does not pull in GTSAM, OpenCV or numba."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_exports(package: str, where: dict[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` resolving each name of ``where`` (name → submodule) on demand
    and caching it in the package's namespace."""

    def __getattr__(name: str) -> Any:
        sub = where.get(name)
        if sub is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{sub}"), name)
        setattr(importlib.import_module(package), name, value)
        return value

    return __getattr__
