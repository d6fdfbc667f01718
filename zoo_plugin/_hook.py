"""Run :func:`zoo_plugin.register` right after ``rl_zoo3`` is first imported, and register this
package's env ids right after ``gymnasium`` is first imported.

The installed ``sb3_grcpo_zoo.pth`` calls :func:`install` at interpreter start. It only
puts a tiny finder on ``sys.meta_path``: nothing of torch, rl_zoo3 or sb3_grcpo is
imported until a program imports ``rl_zoo3`` itself. rl_zoo3 has no plugin entry point
and reads ``--algo`` choices from ``rl_zoo3.utils.ALGOS`` when ``train()`` runs, so this
hook is what makes ``python -m rl_zoo3.train --algo grpcpo ...`` work as typed.

Gymnasium 1.x has no env plugin entry point either, so a process that never imports sb3_grcpo
(a ``SubprocVecEnv`` worker started by forkserver or spawn, a script that only imports gymnasium)
would not know ``HopperShortLeg-v4``. :class:`GymnasiumImportHook` registers the ids after the first
``import gymnasium``; that imports only ``sb3_grcpo``'s light registration (no torch, no MuJoCo).
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
import types
import warnings

TARGET = "rl_zoo3"


class _RegisterAfterExec(importlib.abc.Loader):
    """Wraps rl_zoo3's own loader: execute the package, restore the loader, then register."""

    def __init__(self, loader: importlib.abc.Loader) -> None:
        self.loader = loader

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType | None:
        return self.loader.create_module(spec)

    def exec_module(self, module: types.ModuleType) -> None:
        self.loader.exec_module(module)
        # From here on the package looks exactly as if it had been imported without the hook.
        module.__loader__ = self.loader
        if module.__spec__ is not None:
            module.__spec__.loader = self.loader
        self.after_import()

    def after_import(self) -> None:
        """Register pcpo/grpcpo into the freshly imported rl_zoo3."""
        try:
            import zoo_plugin

            zoo_plugin.register()
        except Exception as error:  # the plain zoo must keep working if our side is broken
            warnings.warn(
                f"sb3-grcpo could not register pcpo/grpcpo into rl_zoo3 ({type(error).__name__}: {error}). "
                "The zoo works without them; `python -m zoo_plugin.train ...` shows the full traceback.",
                RuntimeWarning,
                stacklevel=2,
            )

    def __getattr__(self, name: str):
        return getattr(self.loader, name)


class RLZooImportHook(importlib.abc.MetaPathFinder):
    """One-shot finder: on the first ``import rl_zoo3`` it wraps the real loader and removes itself."""

    def find_spec(self, fullname: str, path=None, target=None) -> importlib.machinery.ModuleSpec | None:
        if fullname != TARGET:
            return None
        uninstall()
        spec = importlib.util.find_spec(fullname)
        if spec is not None and spec.loader is not None:
            spec.loader = _RegisterAfterExec(spec.loader)
        return spec


class _RegisterEnvsAfterExec(_RegisterAfterExec):
    """Wraps gymnasium's loader: execute the package, restore the loader, then register our env ids."""

    def after_import(self) -> None:
        try:
            import sb3_grcpo  # noqa: F401  (its import registers the ids; no torch, no MuJoCo)
        except Exception as error:
            warnings.warn(
                f"sb3-grcpo could not register its env ids ({type(error).__name__}: {error}).", RuntimeWarning, stacklevel=2
            )


class GymnasiumImportHook(importlib.abc.MetaPathFinder):
    """One-shot finder: on the first ``import gymnasium`` it wraps the real loader and removes itself."""

    def find_spec(self, fullname: str, path=None, target=None) -> importlib.machinery.ModuleSpec | None:
        if fullname != "gymnasium":
            return None
        sys.meta_path[:] = [finder for finder in sys.meta_path if not isinstance(finder, GymnasiumImportHook)]
        spec = importlib.util.find_spec(fullname)
        if spec is not None and spec.loader is not None:
            spec.loader = _RegisterEnvsAfterExec(spec.loader)
        return spec


def install() -> None:
    """Put the hooks first on ``sys.meta_path`` (idempotent); act at once where the target is already imported."""
    if "gymnasium" not in sys.modules and not any(isinstance(finder, GymnasiumImportHook) for finder in sys.meta_path):
        sys.meta_path.insert(0, GymnasiumImportHook())
    if TARGET in sys.modules:
        import zoo_plugin

        zoo_plugin.register()
        return
    if not any(isinstance(finder, RLZooImportHook) for finder in sys.meta_path):
        sys.meta_path.insert(0, RLZooImportHook())


def uninstall() -> None:
    sys.meta_path[:] = [finder for finder in sys.meta_path if not isinstance(finder, RLZooImportHook)]
