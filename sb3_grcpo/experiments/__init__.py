"""The paper's evaluation (section V) as resumable, gridded stages: ``sb3-grcpo`` / ``python -m sb3_grcpo.experiments``.

See :mod:`sb3_grcpo.experiments.cli` for the commands, :mod:`~sb3_grcpo.experiments.cells` for what a
cell is and where its files go, :mod:`~sb3_grcpo.experiments.grid` for the Optuna grid engine and
:mod:`~sb3_grcpo.experiments.report` for the tables and figures.
"""

from sb3_grcpo.experiments.cells import Experiment, run_cell
from sb3_grcpo.experiments.cli import main

__all__ = ["Experiment", "main", "run_cell"]
