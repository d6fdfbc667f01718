"""One-off of the second session: complete the ``hyperparams`` entry of ablation cells written before commit
dd3ce85, which recorded the yml's kwargs without the arm's own switch (``ARM_GRPCPO_KWARGS``) or PCPO's
reference-quantile ``cost_limit``. Nothing else in the result files changes.

    python benchmarks/results/evaluation/fix_hyperparams.py runs/evaluation
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sb3_grcpo.experiments.cells import write_json
from sb3_grcpo.experiments.config import ARM_GRPCPO_KWARGS


def main(root: Path) -> None:
    for path in sorted(root.glob("train/*/*/seed*/result.json")):
        result = json.loads(path.read_text())
        recorded = result.get("hyperparams", {})
        missing = {k: v for k, v in ARM_GRPCPO_KWARGS.get(result["method"], {}).items() if recorded.get(k) != v}
        if result["method"] == "pcpo_source_quantile" and recorded.get("cost_limit") != result["cost_limit"]:
            missing["cost_limit"] = result["cost_limit"]
        if missing:
            result["hyperparams"] = {**recorded, **missing}
            write_json(path, result)
            print(path, missing)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
