"""The package's layers: every import (function-level ones included) points to its own layer or a lower one,
and the module-level imports form no cycle."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: Lowest first. A module belongs to the longest prefix listed.
LAYERS: list[tuple[str, ...]] = [
    ("sb3_grcpo.version", "sb3_grcpo.envs", "sb3_grcpo.common", "sb3_grcpo.sources"),
    ("sb3_grcpo.evaluation", "sb3_grcpo.plots"),
    ("sb3_grcpo.pcpo",),
    ("sb3_grcpo.grpcpo", "sb3_grcpo.ppolag"),
    ("sb3_grcpo.hyperparams", "sb3_grcpo.optuna_storage", "sb3_grcpo.videos", "sb3_grcpo.envs.__main__"),
    ("sb3_grcpo.experiments", "zoo_plugin"),
]
#: Siblings of the top layer that must not import each other.
SEPARATE = ("sb3_grcpo.experiments", "zoo_plugin")
#: What ``from sb3_grcpo import NAME`` reaches (the package's lazy exports).
ROOT_EXPORTS = {
    "PCPO": "sb3_grcpo.pcpo",
    "GRPCPO": "sb3_grcpo.grpcpo",
    "PPOLag": "sb3_grcpo.ppolag",
    "register_envs": "sb3_grcpo.envs",
    "sources": "sb3_grcpo.sources",
}


def _prefix(module: str) -> str | None:
    matches = [p for layer in LAYERS for p in layer if module == p or module.startswith(p + ".")]
    return max(matches, key=len) if matches else None


def layer_of(module: str) -> int | None:
    prefix = _prefix(module)
    return None if prefix is None else next(i for i, layer in enumerate(LAYERS) if prefix in layer)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path, module_level_only: bool = False) -> set[str]:
    tree = ast.parse(path.read_text())
    nodes = tree.body if module_level_only else list(ast.walk(tree))
    found: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "sb3_grcpo":
                found |= {ROOT_EXPORTS.get(alias.name, "sb3_grcpo.envs") for alias in node.names}
            else:
                found.add(node.module)
        elif isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
    ours = {name for name in found if name.split(".")[0] in ("sb3_grcpo", "zoo_plugin")}
    return {"sb3_grcpo.envs" if name == "sb3_grcpo" else name for name in ours}


def sources() -> list[Path]:
    return sorted([*(REPO / "sb3_grcpo").rglob("*.py"), *(REPO / "zoo_plugin").rglob("*.py")])


def test_no_import_runs_from_a_lower_layer_to_a_higher_one():
    wrong = []
    for path in sources():
        name = module_name(path)
        if name == "sb3_grcpo":
            continue  # the package root: registers the envs, exports the algorithms lazily
        here = layer_of(name)
        assert here is not None, f"{name} is in no layer: add it to LAYERS"
        for target in imports_of(path):
            there = layer_of(target)
            assert there is not None, f"{name} imports {target}, which is in no layer"
            crosses = {_prefix(name), _prefix(target)} == set(SEPARATE)
            if there > here or crosses:
                wrong.append(f"{name} -> {target}")
    assert wrong == []


def test_the_module_level_imports_form_no_cycle():
    graph = {module_name(path): imports_of(path, module_level_only=True) for path in sources()}

    def cycle_from(start: str) -> list[str] | None:
        stack = [(start, [start])]
        seen: set[str] = set()
        while stack:
            node, trail = stack.pop()
            for target in graph.get(node, ()):
                if target == start:
                    return [*trail, target]
                if target not in seen and target in graph:
                    seen.add(target)
                    stack.append((target, [*trail, target]))
        return None

    cycles = [cycle for cycle in map(cycle_from, graph) if cycle is not None]
    assert cycles == []
