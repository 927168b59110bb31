"""A package's public names, imported on first use (PEP 562), so ``import toolkit`` stays
cheap (no torch, no open3d) and ``mapdiag --help`` fast."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_attributes(
    package: str, public: Mapping[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` for ``package``: ``public`` maps each name to the module
    that defines it."""

    def __getattr__(name: str) -> Any:
        if name not in public:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(public[name]), name)

    def __dir__() -> list[str]:
        return sorted(public)

    return __getattr__, __dir__
