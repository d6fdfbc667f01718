#!/usr/bin/env bash
# Walker2d part of the real run (session 2, started 05:11 UTC), worker 2 of 2, same folder and protocol as Hopper:
# the 400k-step source, Table I, then the comparison seed by seed.
set -u
source "$(dirname "$0")/common.sh"
run $S source --robots Walker2d --budget 400000 --seeds 0 $R
run $S zero-shot --robots Walker2d --variants ShortLeg LongLeg $R
for seed in 0 1 2; do
  run $S compare --robots Walker2d --variants LongLeg ShortLeg --seeds $seed --budget 150000 $R
done
