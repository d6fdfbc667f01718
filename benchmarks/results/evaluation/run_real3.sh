#!/usr/bin/env bash
# Third part of the real run (session 2, started 05:11 UTC), worker 1 of 2: Hopper's missing seed-2 comparison
# cells, then the ablation arms seed by seed (grpcpo_chain first, since it has not run yet).
set -u
source "$(dirname "$0")/common.sh"
A="ablate --robots Hopper --variants LongLeg --budget 150000"
run $S compare --robots Hopper --variants LongLeg ShortLeg --seeds 2 --budget 150000 $R
run $S $A --seeds 0 --arms grpcpo_chain $R
for seed in 1 2; do
  for arm in pcpo_source_quantile grpcpo_no_risk_net grpcpo_fixed_threshold grpcpo_random_init grpcpo_chain; do
    run $S $A --seeds $seed --arms $arm $R
  done
done
