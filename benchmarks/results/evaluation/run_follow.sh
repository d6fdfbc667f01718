#!/usr/bin/env bash
# Once run_walker.sh has finished: the Hopper comparison's seeds 3 and 4, beside run_walker_join.sh.
set -u
cd "$(dirname "$0")/../../.."
R="--results-dir runs/evaluation --eval-freq 10000 --eval-episodes 5 --workers 1"
S="python -m sb3_grcpo.experiments"
run() { echo "=== $(date -u +%H:%M:%S) $*"; "$@"; echo "=== $(date -u +%H:%M:%S) rc=$?"; }
while pgrep -f run_walker.sh > /dev/null; do sleep 30; done
for seed in 3 4; do
  run $S compare --robots Hopper --variants LongLeg ShortLeg --seeds $seed --budget 150000 $R
done
