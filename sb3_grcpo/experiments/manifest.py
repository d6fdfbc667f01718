"""The results folder's manifest: what makes two runs' cells comparable, checked before any work.

``manifest.json`` records the package version and the settings every cell depends on (env
version, hyperparameter overrides, evaluation protocol, source seed, and each stage group's
budget), and the commit of the package's checkout that made the folder. A command whose settings differ
from the folder's is refused, naming the difference: a folder made by another version of the package (whose
algorithms' defaults may differ) is not resumed.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

from sb3_grcpo.experiments.cells import LOCK_FILE, Experiment
from sb3_grcpo.experiments.config import ENV_VERSION
from sb3_grcpo.experiments.files import write_json
from sb3_grcpo.version import __version__

MANIFEST_FILE = "manifest.json"

#: What the manifest records but does not compare: the budgets (checked per group) and the commit that made it.
UNCOMPARED_SETTINGS = ("budgets", "commit")


def package_commit() -> str | None:
    """
    The git commit of the package's checkout, for the manifest.

    :return: the commit (with ``+dirty`` for uncommitted changes), None when the package is not run from a git
        checkout (an installed wheel)
    """
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", "."],
            cwd=here.parent,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{commit}+dirty" if status else commit


def recorded_overrides(overrides: dict[str, dict[str, Any]]) -> dict[str, dict[str, str]]:
    """Overrides as a manifest records them: per algorithm with any, each value's ``repr``, sorted."""
    return {algo: {k: repr(v) for k, v in sorted(kv.items())} for algo, kv in sorted(overrides.items()) if kv}


def compatibility_settings(experiment: Experiment) -> dict[str, Any]:
    """The settings a results folder's cells share (everything but the budgets)."""
    return {
        "package": "sb3-grcpo",
        "version": __version__,
        "env_version": ENV_VERSION,
        "overrides": recorded_overrides(experiment.overrides),
        "eval_freq": experiment.eval_freq,
        "eval_episodes": experiment.eval_episodes,
        "final_eval_episodes": experiment.final_eval_episodes,
        "source_seed": experiment.source_seed,
        # only when given, so that folders made before the option stay compatible
        **({"hyperparams_dir": str(Path(experiment.hyperparams_dir).resolve())} if experiment.hyperparams_dir else {}),
    }


def comparable_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """The settings as two folders are compared: all but :data:`UNCOMPARED_SETTINGS`."""
    return {key: value for key, value in settings.items() if key not in UNCOMPARED_SETTINGS}


def read_manifest(results_dir: Path) -> dict[str, Any] | None:
    path = results_dir / MANIFEST_FILE
    if not path.is_file():
        return None
    with path.open() as handle:
        return json.load(handle)


def check_manifest(experiment: Experiment, budget_group: str | None, write: bool = True) -> dict[str, Any]:
    """Check ``experiment`` against the folder's manifest (creating or extending it when ``write``).

    :param experiment: the command's settings
    :param budget_group: the budget group of a command that trains with ``experiment.budget``: "source" (the source
        cells) or "train" (the training cells compare and ablate share); None for a command that trains nothing
    :param write: record the settings (the first command in a folder, or a new budget group)
    :return: the manifest
    :raises ValueError: when the folder was made with other settings
    """
    root = experiment.root
    wanted = compatibility_settings(experiment)
    manifest = read_manifest(root)
    if manifest is None:
        if any(root.glob("*/*/*/seed*/result.json")):
            raise ValueError(
                f"The results folder {root} holds cells but no {MANIFEST_FILE}: they come from another tool or version and "
                "cannot be checked for compatibility. Use a new --results-dir."
            )
        manifest = {**wanted, "commit": package_commit(), "budgets": {}}
    else:
        recorded = comparable_settings(manifest)
        differences = [
            f"{key}: folder has {recorded.get(key)!r}, this command {value!r}"
            for key, value in comparable_settings(wanted).items()
            if recorded.get(key) != value
        ]
        if differences:
            raise ValueError(
                f"The results folder {root} holds cells of an incompatible run ({'; '.join(differences)}). "
                "Use a new --results-dir, or repeat the folder's settings (see its manifest.json)."
            )
    budgets = manifest.setdefault("budgets", {})
    if budget_group is not None:
        recorded = budgets.get(budget_group)
        if recorded is not None and recorded != experiment.budget:
            raise ValueError(
                f"The results folder {root} holds {budget_group} cells trained with --budget {recorded}, "
                f"not {experiment.budget}: rerun with --budget {recorded} to resume, or use a new --results-dir."
            )
        budgets[budget_group] = experiment.budget
    if write:
        root.mkdir(parents=True, exist_ok=True)
        write_json(root / MANIFEST_FILE, manifest)
    return manifest


#: The cell kinds that no setting of the constrained algorithms touches (PPO sources, and their zero-shot evaluation),
#: so a new folder can start from another folder's, made by another version of the package.
ADOPTABLE_KINDS = ("source", "zero-shot")


def adopt_cells(old_root: Path, new_root: Path, overrides: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """Start ``new_root`` from the source and zero-shot cells of ``old_root``, so that they are not trained again.

    The cells are copied, and the new manifest keeps the old one's protocol and overrides (the sources were trained
    with them), the source budget, and this version and commit: the training cells made there are this version's.
    ``overrides`` of the algorithms other than PPO, which the sources do not depend on, are added to the folder's.

    :param old_root: a results folder with a manifest and source cells
    :param new_root: a folder without a manifest or cells (created)
    :param overrides: the new folder's overrides (:func:`~sb3_grcpo.experiments.config.parse_overrides`); PPO's must
        be the old folder's
    :return: the new manifest
    :raises ValueError: when ``old_root`` has no manifest or no source cells, ``new_root`` already holds a run, or
        PPO's overrides differ from those the sources were trained with
    """
    old_root, new_root = Path(old_root), Path(new_root)
    manifest = read_manifest(old_root)
    if manifest is None or not (old_root / "source").is_dir():
        raise ValueError(f"{old_root} has no {MANIFEST_FILE} or no source cells to adopt: give a results folder of sources.")
    if read_manifest(new_root) is not None or any(new_root.glob("*/*/*/seed*/result.json")):
        raise ValueError(f"{new_root} already holds a run: adopt into a new --results-dir.")
    for kind in ADOPTABLE_KINDS:
        if (old_root / kind).is_dir():
            shutil.copytree(old_root / kind, new_root / kind, ignore=shutil.ignore_patterns(LOCK_FILE))
    budgets = {group: budget for group, budget in manifest.get("budgets", {}).items() if group == "source"}
    kept = {key: value for key, value in manifest.items() if key not in ("update_defaults", *UNCOMPARED_SETTINGS)}
    given = recorded_overrides(overrides or {})
    if overrides is not None and given.get("ppo", {}) != kept.get("overrides", {}).get("ppo", {}):
        raise ValueError(
            f"{old_root}'s sources were trained with PPO's overrides {kept.get('overrides', {}).get('ppo', {})}, not "
            f"{given.get('ppo', {})}: give theirs, or train new sources."
        )
    merged = {**kept.get("overrides", {}), **{algo: kv for algo, kv in given.items() if algo != "ppo"}}
    kept["overrides"] = dict(sorted(merged.items()))
    adopted = {**kept, "version": __version__, "commit": package_commit(), "budgets": budgets}
    write_json(new_root / MANIFEST_FILE, adopted)
    return adopted
