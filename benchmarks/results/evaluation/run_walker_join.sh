#!/usr/bin/env bash
# Started beside run_real3.sh: once it has finished (Hopper's ablations done), this worker joins run_walker.sh's
# Walker2d comparison (same commands, hence the same Optuna studies; cell locks keep the two apart), then the
# Hopper comparison's seeds 3 and 4 (the paper's 5 seeds), which run_follow.sh joins.
set -u
source "$(dirname "$0")/common.sh"
while pgrep -f run_real3.sh > /dev/null; do sleep 30; done
for seed in 1 2 0; do
  run $S compare --robots Walker2d --variants LongLeg ShortLeg --seeds $seed --budget 150000 $R
done
for seed in 3 4; do
  run $S compare --robots Hopper --variants LongLeg ShortLeg --seeds $seed --budget 150000 $R
done
