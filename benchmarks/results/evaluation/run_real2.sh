#!/usr/bin/env bash
# Second part of the real run (replaces run_real.sh's remaining lines at 04:08 UTC): the ablation arms one
# by one in priority order, so the arms that finish before the session ends are the most informative ones.
set -u
cd "$(dirname "$0")/../../.."
R="--results-dir runs/evaluation --eval-freq 10000 --eval-episodes 5 --workers 1"
S="python -m sb3_grcpo.experiments"
A="ablate --robots Hopper --variants LongLeg --budget 150000"
run() { echo "=== $(date -u +%H:%M:%S) $*"; "$@"; echo "=== $(date -u +%H:%M:%S) rc=$?"; }
run $S compare --robots Hopper --variants ShortLeg --seeds 0 --budget 150000 $R
for arm in pcpo_source_quantile grpcpo_no_risk_net grpcpo_fixed_threshold grpcpo_random_init grpcpo_chain; do
  run $S $A --seeds 0 --arms $arm $R
done
run $S report $R --out benchmarks/results/evaluation
