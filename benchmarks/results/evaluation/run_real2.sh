#!/usr/bin/env bash
# Second part of the real run (replaces run_real.sh's remaining lines at 04:08 UTC): the ablation arms one
# by one in priority order, so the arms that finish before the session ends are the most informative ones.
set -u
source "$(dirname "$0")/common.sh"
A="ablate --robots Hopper --variants LongLeg --budget 150000"
run $S compare --robots Hopper --variants ShortLeg --seeds 0 --budget 150000 $R
for arm in pcpo_source_quantile grpcpo_no_risk_net grpcpo_fixed_threshold grpcpo_random_init grpcpo_chain; do
  run $S $A --seeds 0 --arms $arm $R
done
run $S report $R --out benchmarks/results/evaluation
