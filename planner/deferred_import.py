"""Defer modules that libraries import at load time but use only for plotting (toppra imports matplotlib.pyplot)."""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types


class _DeferredModule(types.ModuleType):
    """Stands in for a module until one of its attributes is used, then imports it and forwards to it."""

    def __getattr__(self, attr: str):
        name = self.__name__
        parent, _, child = name.rpartition(".")
        if sys.modules.get(name) is self:
            del sys.modules[name]
            if parent and getattr(sys.modules.get(parent), child, None) is self:
                delattr(sys.modules[parent], child)
        return getattr(importlib.import_module(name), attr)


def defer_module(name: str) -> None:
    """Let `import name` succeed now and run the module only when an attribute of it is first used.

    After that first use, `sys.modules[name]` is the real module; earlier importers keep a forwarding stand-in.
    A module already imported, or whose top-level package is not installed, is left alone. Parent packages not
    imported yet are deferred too (`import a.b` binds the package `a`), so deferring `matplotlib.pyplot` runs
    none of matplotlib.
    """
    if name in sys.modules:
        return
    top = name.partition(".")[0]
    try:
        if importlib.util.find_spec(top) is None:    # a top-level lookup imports nothing
            return
    except (ModuleNotFoundError, ValueError):
        return
    parts = name.split(".")
    for i in range(1, len(parts) + 1):
        full = ".".join(parts[:i])
        if full in sys.modules:
            continue
        module = _DeferredModule(full, f"deferred import of {full}")
        sys.modules[full] = module
        if i > 1:
            setattr(sys.modules[".".join(parts[:i - 1])], parts[i - 1], module)
