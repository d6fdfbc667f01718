"""RL Zoo plugin of sb3-grcpo: ``pcpo`` and ``grpcpo`` for ``python -m rl_zoo3.train/enjoy``.

After ``pip install .`` a one-line ``sb3_grcpo_zoo.pth`` in site-packages runs
:func:`register` right after ``rl_zoo3`` is first imported (see :mod:`zoo_plugin._hook`),
so the zoo's own commands accept ``--algo pcpo`` / ``--algo grpcpo``. Where that hook is
absent (an editable install), ``python -m zoo_plugin.train`` and
``python -m zoo_plugin.enjoy`` take the same arguments.

This module stays import-light: it is imported at interpreter start by the ``.pth``.
"""

from __future__ import annotations

__all__ = ["register"]


def register() -> None:
    """Register pcpo/grpcpo, their samplers, converters, default hyperparameter files and the
    cost-aware evaluation callbacks into rl_zoo3 (idempotent). See :mod:`zoo_plugin.registration`."""
    from zoo_plugin.registration import register as _register

    _register()
