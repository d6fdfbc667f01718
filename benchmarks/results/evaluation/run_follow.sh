#!/usr/bin/env bash
# Once run_walker.sh has finished: the Hopper comparison's seeds 3 and 4, beside run_walker_join.sh.
set -u
source "$(dirname "$0")/common.sh"
while pgrep -f run_walker.sh > /dev/null; do sleep 30; done
for seed in 3 4; do
  run $S compare --robots Hopper --variants LongLeg ShortLeg --seeds $seed --budget 150000 $R
done
