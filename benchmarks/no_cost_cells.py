"""
The cells whose source (almost) never incurs cost on their body, judged against the no-cost limit: for every GRPCPO
cell of a snapshot whose reference quantile at delta_target is below that limit (so that the limit is now the floor),
and every PCPO cell at that cell's reference quantile, the final stochastic cost against
:func:`sb3_grcpo.grpcpo.phase1.no_cost_limit` (one cost unit per rollout, or the Jeffreys bound of a short Phase 1)
beside the limit the cell was trained with, each within one standard error of the 50 final episodes (the report's
limit table).

    python benchmarks/no_cost_cells.py --cells benchmarks/results/cost_measure/every_violation/cells \\
        --out benchmarks/results/update_default/no_cost_limit.csv
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_grcpo.experiments.arms import ARMS
from sb3_grcpo.experiments.cells import RESULT_FILE
from sb3_grcpo.experiments.files import write_csv
from sb3_grcpo.experiments.report.tables import cells_frame, limit_table, load_results
from sb3_grcpo.grpcpo.phase1 import no_cost_limit


def reference_cell(root: Path, result: dict[str, Any]) -> dict[str, Any] | None:
    """The GRPCPO cell whose Phase 1 sets a cell's limit: the cell itself, or a PCPO arm's ``limit_from`` cell."""
    if "grpcpo" in result:
        return result
    spec = ARMS.get(result["method"])
    if spec is None or spec.limit_from is None:
        return None
    path = root / "train" / result["env"] / spec.limit_from / f"seed{result['seed']}" / RESULT_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def no_cost_table(root: Path) -> pd.DataFrame:
    """One row per cell whose reference saw no cost (see the module's docstring; one env per rollout, as the
    evaluation's cells have)."""
    results = load_results(root)
    limits = limit_table(cells_frame(results)).set_index(["env", "method", "seed"])
    rows = []
    for result in results:
        reference = reference_cell(root, result) if result["kind"] == "train" else None
        if reference is None or (result["env"], result["method"], result["seed"]) not in limits.index:
            continue
        phase1 = reference["grpcpo"]
        lengths = np.asarray(phase1["reference_lengths"], dtype=float)
        measure = str(reference.get("cost_measure", "episode"))
        n_steps = int(reference.get("hyperparams", {}).get("n_steps", 2048))
        limit = no_cost_limit(int(lengths.sum()), measure, n_steps, 1, float(lengths.mean()))
        if phase1.get("reference_quantile_at_delta_target", np.inf) >= limit:
            continue  # the source's reference quantile is above the floor: Phase 1 saw cost enough
        row = limits.loc[(result["env"], result["method"], result["seed"])]
        rows.append(
            {
                "env": result["env"],
                "method": result["method"],
                "seed": result["seed"],
                "measure": row["measure"],
                "trained_limit": row["final_limit"],
                "no_cost_limit": limit,
                "stochastic_cost": row["stochastic_cost"],
                "standard_error": row["standard_error"],
                "within_trained_limit": bool(row["within_limit"]),
                "within_no_cost_limit": bool(row["stochastic_cost"] <= limit + row["standard_error"]),
            }
        )
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", type=Path, required=True, help="a snapshot folder (cells/, with its manifest)")
    parser.add_argument("--out", type=Path, default=None, help="CSV to write (default: none)")
    args = parser.parse_args(argv)
    table = no_cost_table(args.cells)
    with pd.option_context("display.width", 250):
        print(table.to_string(index=False, float_format=lambda value: f"{value:.4g}"))
        print(table.groupby("method")[["within_trained_limit", "within_no_cost_limit"]].sum().to_string())
    if args.out is not None:
        write_csv(args.out, table)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
