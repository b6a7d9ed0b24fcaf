"""A package's public names served from its modules on first use, so that importing the package imports no JAX."""

from __future__ import annotations

import importlib
from collections.abc import Callable


def lazy_exports(package: str, homes: dict[str, str]) -> tuple[Callable[[str], object], list[str]]:
    """``(__getattr__, __all__)`` for the package ``package`` whose public names live in its modules (``homes``:
    each name's module, relative to the package); a module is imported when one of its names is first read."""

    def __getattr__(name: str):
        if name in homes:
            return getattr(importlib.import_module(f".{homes[name]}", package), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__, sorted(homes)
