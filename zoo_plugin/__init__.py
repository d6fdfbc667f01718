"""RL Zoo plugin of sb3-grcpo: ``pcpo`` and ``grpcpo`` for ``python -m rl_zoo3.train/enjoy``.

After ``pip install .`` a one-line ``sb3_grcpo_zoo.pth`` in site-packages runs
:func:`register` right after ``rl_zoo3`` is first imported (see :mod:`zoo_plugin._hook`),
so the zoo's own commands accept ``--algo pcpo`` / ``--algo grpcpo``. Where that hook is
absent (an editable install), ``python -m zoo_plugin.train`` and
``python -m zoo_plugin.enjoy`` take the same arguments.

This module stays import-light: it is imported at interpreter start by the ``.pth``.
"""

from __future__ import annotations

__all__ = ["register", "run_zoo_command"]


def register() -> None:
    """Register pcpo/grpcpo and their samplers and converters into rl_zoo3, and patch its hyperparameter
    reading (default files, checks, sources, cost-aware evaluation callbacks); idempotent. Each patch and
    the zoo function it stands in for: :mod:`zoo_plugin.registration`."""
    from zoo_plugin.registration import register as _register

    _register()


def run_zoo_command(command: str) -> None:
    """Run the zoo's ``python -m rl_zoo3.{command}`` (``train`` or ``enjoy``, same arguments) with pcpo/grpcpo
    registered, on one torch thread unless ``--num-threads`` says otherwise (faster on CPU for these small networks)."""
    import importlib
    import sys

    import torch as th

    if "--num-threads" not in sys.argv:
        th.set_num_threads(1)
    register()
    getattr(importlib.import_module(f"rl_zoo3.{command}"), command)()
