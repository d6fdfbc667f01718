#!/usr/bin/env bash
# The real run of the evaluation (see COMMANDS.md): resumable stages in priority order, one worker.
# Models and cells: runs/evaluation (gitignored); published tables/figures: benchmarks/results/evaluation.
set -u
source "$(dirname "$0")/common.sh"
run $S source --robots Hopper --budget 400000 --seeds 0 $R
run $S zero-shot --robots Hopper --variants ShortLeg LongLeg $R
run $S compare --robots Hopper --variants LongLeg --seeds 0 --budget 150000 $R
run $S compare --robots Hopper --variants ShortLeg --seeds 0 --budget 150000 $R
run $S ablate --robots Hopper --variants LongLeg --seeds 0 --budget 150000 $R
run $S compare --robots Hopper --variants ShortLeg LongLeg --seeds 0 1 2 --budget 150000 $R
run $S ablate --robots Hopper --variants LongLeg --seeds 0 1 2 --budget 150000 $R
run $S report $R --out benchmarks/results/evaluation
