"""The paper's evaluation (section V) as resumable, gridded stages: ``sb3-grcpo`` / ``python -m sb3_grcpo.experiments``.

See :mod:`sb3_grcpo.experiments.cli` for the commands, :mod:`~sb3_grcpo.experiments.arms` for what each
arm trains, :mod:`~sb3_grcpo.experiments.cells` for what a cell is and where its files go,
:mod:`~sb3_grcpo.experiments.grid` for the Optuna grid engine and
:mod:`~sb3_grcpo.experiments.report` for the tables and figures.

The runner needs the ``experiments`` extra (optuna, pandas, filelock, matplotlib, ...), which a core install
(``pip install sb3-grcpo``) lacks. This package's own import therefore loads none of it: :func:`main` (the
``sb3-grcpo`` entry point) names the missing extra instead of a traceback, and ``Experiment`` / ``run_cell``
are imported on first use.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence
from typing import Any

__all__ = ["EXTRA_MODULES", "Experiment", "main", "run_cell"]

#: The top-level modules of the ``experiments`` extra that the runner imports (setup.cfg's ``experiments``).
EXTRA_MODULES = frozenset({"optuna", "pandas", "matplotlib", "filelock", "tabulate"})


def main(argv: Sequence[str] | None = None) -> int:
    """The ``sb3-grcpo`` command (:func:`sb3_grcpo.experiments.cli.main`).

    :return: the exit status: 2 with a message naming ``pip install "sb3-grcpo[experiments]"`` when that
        extra is not installed
    """
    try:
        from sb3_grcpo.experiments.cli import main as cli_main
    except ModuleNotFoundError as error:
        if (error.name or "").split(".")[0] not in EXTRA_MODULES:
            raise
        print(
            f"sb3-grcpo: error: the experiment runner needs the 'experiments' extra, and {error.name!r} is not "
            'installed: pip install "sb3-grcpo[experiments]" (or ".[experiments]" from a checkout).',
            file=sys.stderr,
        )
        return 2
    return cli_main(argv)


#: Names this package exports from its modules, imported on first use (they need the extra).
_LAZY_EXPORTS = {"Experiment": "sb3_grcpo.experiments.cells", "run_cell": "sb3_grcpo.experiments.run"}


def __getattr__(name: str) -> Any:
    if name not in _LAZY_EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_LAZY_EXPORTS[name]), name)
