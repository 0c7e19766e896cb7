"""PEP 562 lazy attributes for package ``__init__`` modules.

A package that re-exports names from its submodules imports each submodule on
first use of one of its names, so that importing one light submodule (e.g. the
Monte-Carlo kernel in a worker process) does not import its heavy siblings
(scipy.stats, pandas).
"""

from __future__ import annotations

import importlib


def lazy_exports(package: str, names: dict[str, str]):
    """``(__getattr__, __dir__)`` for ``package``, loading ``names`` (``{name: module}``) on first use."""
    def __getattr__(name):
        if name in names:
            value = getattr(importlib.import_module(names[name]), name)
            setattr(importlib.import_module(package), name, value)
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__():
        return sorted(set(vars(importlib.import_module(package))) | set(names))

    return __getattr__, __dir__
