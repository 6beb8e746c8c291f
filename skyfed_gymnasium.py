"""Registers SkyFed's Gymnasium ids whenever gymnasium is imported.

The distribution installs ``skyfed-gymnasium.pth``, which imports this module
at interpreter start-up: it only adds a finder that waits for ``gymnasium``
to be imported (by anyone, in any process, subprocess vector-env workers
included), then registers :data:`mjsim.ENV_IDS`, so ``gymnasium.make(
"skyfed/UavMec-v0")`` works without importing ``mjsim`` first. Gymnasium 1.x
no longer loads registration plugins itself. Nothing heavy is imported before
gymnasium is, and a failure here never breaks the interpreter.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys

_TARGET = "gymnasium"


def _register() -> None:
    try:
        import mjsim  # noqa: F401  (importing it registers the ids; it is light: no mujoco, no torch)
    except Exception as e:  # never take the user's gymnasium import down with us
        print(f"skyfed: could not register its Gymnasium environments: {e}", file=sys.stderr)


class _Loader(importlib.abc.Loader):
    def __init__(self, inner):
        self._inner = inner

    def create_module(self, spec):
        return self._inner.create_module(spec)

    def exec_module(self, module):
        self._inner.exec_module(module)
        _register()


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name != _TARGET:
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is not None and spec.loader is not None:
            spec.loader = _Loader(spec.loader)
        return spec


def install() -> None:
    """Register at once if gymnasium is already imported, else when it is."""
    if _TARGET in sys.modules:
        _register()
    elif not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())


install()
