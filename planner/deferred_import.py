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
    A module already imported, or not installed, is left alone. Its parent packages are imported now.
    """
    if name in sys.modules:
        return
    try:
        if importlib.util.find_spec(name) is None:
            return
    except ModuleNotFoundError:
        return
    module = _DeferredModule(name, f"deferred import of {name}")
    sys.modules[name] = module
    parent, _, child = name.rpartition(".")
    if parent:
        setattr(sys.modules[parent], child, module)
