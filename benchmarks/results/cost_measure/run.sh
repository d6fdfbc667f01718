#!/usr/bin/env bash
# The cost-measure study: both cost measures at the committed evaluation's budget, from the committed sources.
#
#   bash benchmarks/results/cost_measure/run.sh              # all three seeds, seed by seed
#   SEEDS="0" bash benchmarks/results/cost_measure/run.sh    # one seed
#   PART=report bash benchmarks/results/cost_measure/run.sh  # only the report, from the committed cells
#   PART=snapshot ... run.sh   # snapshot the cells finished so far (while workers run), then report
#   RESULTS=runs/cost_measure_xf OUT=benchmarks/results/cost_measure/cross_fit bash benchmarks/results/cost_measure/run.sh
#       # the study again with the cross-fitted projection test and the rollout reference (PCPO's test on each
#       # update), its snapshot and report in OUT beside the committed one
#   RESULTS=runs/cost_measure_ev OUT=benchmarks/results/cost_measure/every_violation bash ...run.sh
#       # the same with today's defaults (every violated update projected)
#
# Bodies HopperLongLeg, HopperShortLeg, Walker2dLongLeg; arms grpcpo, grpcpo_rate, pcpo_source_quantile,
# pcpo_source_quantile_rate, pcpo_rate (`sb3-grcpo measure`); 150k steps per cell, an evaluation every 10k steps
# x 5 episodes, 50 final deterministic episodes: the committed evaluation's protocol. The sources are the committed
# 400k-step PPO sources (benchmarks/results/evaluation/cells/source), copied into RESULTS, so nothing is retrained.
# Every cell resumes (finished cells are skipped); a second copy with the same RESULTS joins the same studies.
# The committed cells were made by sb3-grcpo 0.1.0 (their manifest.json), whose cross-fitted update applied PCPO's
# test on each update; a run of this script trains this version's update in a new results folder.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cd "$HERE/../../.."
RESULTS="${RESULTS:-runs/cost_measure}"
WORKERS="${WORKERS:-1}"
SEEDS="${SEEDS:-0 1 2}"
PART="${PART:-all}"
OUT="$(mkdir -p "${OUT:-$HERE}" && cd "${OUT:-$HERE}" && pwd)"
S=(python -m sb3_grcpo.experiments)
R=(--results-dir "$RESULTS" --eval-freq 10000 --eval-episodes 5 --workers "$WORKERS" --budget 150000)

if [[ "$PART" == all ]]; then
  mkdir -p "$RESULTS"
  [ -f "$RESULTS/manifest.json" ] || "${S[@]}" adopt --from benchmarks/results/evaluation/cells --results-dir "$RESULTS"
  for seed in $SEEDS; do
    "${S[@]}" measure --robots Hopper --variants LongLeg ShortLeg --seeds "$seed" "${R[@]}"
    "${S[@]}" measure --robots Walker2d --variants LongLeg --seeds "$seed" "${R[@]}"
  done
fi
if [[ "$PART" != report ]]; then  # the finished cells' small files, progress.csv included (the constraint's activity)
  bash benchmarks/snapshot_cells.sh "$RESULTS" "$OUT/cells"
fi
"${S[@]}" report --results-dir "$OUT/cells" --out "$OUT"
