"""The cells of the evaluation grid: their ids, their folders, and when a cell counts as finished.

A cell (:class:`Cell`) is named by a path-like id that is also its folder under the results directory:

=========================================  ==========================================================
``source/{Robot}Tilt-v4/ppo/seed{s}``      PPO source on the stock body (the ``ppo`` arm)
``zero-shot/{env}/source/seed{s}``         the source run unchanged on a body ({env} includes Tilt)
``train/{env}/{method}/seed{s}``           an arm trained on a target variant (every study)
=========================================  ==========================================================

Compare and ablate share ``train/`` cells: the full GRPCPO cell of the ablation is the comparison's.

A cell folder holds ``model.zip`` and ``vecnormalize.pkl`` (training cells), ``eval.csv``
(periodic deterministic evaluation), ``train_episodes.csv`` (every training episode's stochastic
return, cost, length), ``progress.csv`` (the SB3 logger) and, written atomically last,
``result.json``: a cell is finished exactly when that file exists. While a process runs a cell it
holds the folder's ``.lock`` (:func:`~sb3_grcpo.experiments.run.claim_cell`). What a cell trains is its
arm (:mod:`~sb3_grcpo.experiments.arms`), built by :mod:`~sb3_grcpo.experiments.models` and run by
:mod:`~sb3_grcpo.experiments.run`. A committed snapshot of a results folder stores the CSV files xz-compressed
(``eval.csv.xz``); every reader takes either form (:func:`~sb3_grcpo.experiments.files.read_cell_csv`).
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sb3_grcpo.envs.registration import SOURCE_VARIANT, env_id
from sb3_grcpo.experiments.config import split_env_id

RESULT_FILE = "result.json"
MODEL_FILE = "model.zip"
LOCK_FILE = ".lock"


@dataclass
class Experiment:
    """The settings shared by every cell of a results folder.

    :param results_dir: where cells live
    :param budget: environment steps of a training cell (``source`` and ``train`` each have theirs)
    :param overrides: per algorithm hyperparameter overrides on top of the yml files
    :param eval_freq: steps between periodic evaluations
    :param eval_episodes: episodes per periodic evaluation
    :param final_eval_episodes: episodes of the final evaluation (the paper: 50)
    :param source_seed: which source seed the transfer methods start from
    :param hyperparams_dir: a folder of the user's own hyperparameter files (None: the package's)
    """

    results_dir: str
    budget: int = 0
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    eval_freq: int = 10_000
    eval_episodes: int = 10
    final_eval_episodes: int = 50
    source_seed: int = 0
    hyperparams_dir: str | None = None

    @property
    def root(self) -> Path:
        return Path(self.results_dir)


# ------------------------------------------------------------------------------------------ ids
#: The kinds of cell, in the order the stages make them.
CELL_KINDS: tuple[str, ...] = ("source", "zero-shot", "train")


@dataclass(frozen=True)
class Cell:
    """One cell of the grid: ``{kind}/{env}/{method}/seed{seed}``, which is also its folder.

    :param kind: "source", "zero-shot" or "train"
    :param env: the env id (``HopperLongLeg-v4``)
    :param method: the trained method, ``ppo`` for a source, ``source`` for a zero-shot evaluation
    :param seed: the seed
    """

    kind: str
    env: str
    method: str
    seed: int

    def __post_init__(self) -> None:
        if self.kind not in CELL_KINDS:
            raise ValueError(f"Unknown cell kind {self.kind!r}: use one of {list(CELL_KINDS)}.")

    @classmethod
    def parse(cls, cell_id: str) -> Cell:
        """``"train/HopperLongLeg-v4/pcpo/seed0"`` -> ``Cell("train", "HopperLongLeg-v4", "pcpo", 0)``.

        :raises ValueError: when ``cell_id`` is not ``{kind}/{env}/{method}/seed{n}``
        """
        parts = cell_id.split("/")
        if len(parts) != 4 or not parts[3].startswith("seed") or not parts[3].removeprefix("seed").isdigit():
            raise ValueError(f"Malformed cell id {cell_id!r}: expected {{kind}}/{{env}}/{{method}}/seed{{n}}.")
        kind, env, method, seed = parts
        return cls(kind, env, method, int(seed.removeprefix("seed")))

    @classmethod
    def of(cls, cell: Cell | str) -> Cell:
        """``cell`` itself, or the cell a cell id names (the grid hands out ids)."""
        return cell if isinstance(cell, Cell) else cls.parse(cell)

    @property
    def id(self) -> str:
        """The cell id, e.g. ``"train/HopperLongLeg-v4/pcpo/seed0"`` (its folder under the results directory)."""
        return f"{self.kind}/{self.env}/{self.method}/seed{self.seed}"

    def __str__(self) -> str:
        return self.id

    def __fspath__(self) -> str:
        return self.id


def source_cell(robot: str, seed: int) -> Cell:
    return Cell("source", env_id(robot, SOURCE_VARIANT), "ppo", seed)


def zero_shot_cell(env: str, seed: int) -> Cell:
    return Cell("zero-shot", env, "source", seed)


def train_cell(env: str, method: str, seed: int) -> Cell:
    return Cell("train", env, method, seed)


def robot_of(env: str) -> str:
    """``"HopperLongLeg-v4"`` -> ``"Hopper"``."""
    return split_env_id(env)[0]


def cell_dir(experiment: Experiment, cell: Cell | str) -> Path:
    return experiment.root / Cell.of(cell).id


def damage(experiment: Experiment, cell: Cell | str) -> str | None:
    """What makes a cell's result unusable although ``result.json`` exists: a ``result.json`` that is not
    complete JSON, or a ``model.zip`` whose zip directory is cut off (a copy that stopped, a full disk).

    :return: the problem, or None when the files are complete (or ``result.json`` is absent)
    """
    folder = cell_dir(experiment, cell)
    try:
        json.loads((folder / RESULT_FILE).read_text())
    except FileNotFoundError:
        return None
    except (ValueError, UnicodeDecodeError) as error:
        return f"{RESULT_FILE} is not complete JSON ({error})"
    model = folder / MODEL_FILE
    if model.is_file():
        try:
            with zipfile.ZipFile(model):
                pass
        except zipfile.BadZipFile as error:
            return f"{MODEL_FILE} is not a complete zip archive ({error})"
    return None


def is_finished(experiment: Experiment, cell: Cell | str) -> bool:
    """A cell is finished when its result file exists and neither it nor the model is damaged (:func:`damage`)."""
    return (cell_dir(experiment, cell) / RESULT_FILE).is_file() and damage(experiment, cell) is None


def read_result(experiment: Experiment, cell: Cell | str) -> dict[str, Any]:
    with (cell_dir(experiment, cell) / RESULT_FILE).open() as handle:
        return json.load(handle)


def source_dir(experiment: Experiment, robot: str) -> Path:
    """The finished source run folder of ``robot`` (the zip + vecnormalize.pkl).

    :raises FileNotFoundError: when ``sb3-grcpo source`` has not produced it
    """
    cell = source_cell(robot, experiment.source_seed)
    if not is_finished(experiment, cell):
        raise FileNotFoundError(
            f"The {robot} source ({experiment.root / cell}) is missing: run "
            f"`sb3-grcpo source --robots {robot} --seeds {experiment.source_seed} --results-dir {experiment.results_dir}` "
            "first (`sb3-grcpo pipeline` does it)."
        )
    return cell_dir(experiment, cell)
