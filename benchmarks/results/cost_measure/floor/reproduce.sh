#!/usr/bin/env bash
# GRPCPO's cells of the cost-measure study on the bodies where the source never tilts (HopperShortLeg,
# Walker2dLongLeg), rerun with the limit floored at the lowest reference episode's cost (risk_limit_floor, the
# default since this rerun). The cells they sit beside: ../cross_fit (the same settings, no floor; final limits of
# -0.18 and -0.09 tilted steps per episode, -0.00017 and -0.00018 per step).
#
#   bash benchmarks/results/cost_measure/floor/reproduce.sh              # run (or resume), snapshot, report
#   SEEDS="0 1" bash benchmarks/results/cost_measure/floor/reproduce.sh  # more seeds
#   PART=snapshot bash ...reproduce.sh   # snapshot the finished cells (while the run goes on), then report
#   PART=report bash ...reproduce.sh     # only the report, from the committed cells
#
# The four committed cells were trained before result.json reported the floored limits: their "grpcpo" block was
# rewritten from their saved models with sb3_grcpo.experiments.results.grpcpo_info (final limit 0 on all four, where
# they had the unfloored quantile); training, evaluation and progress.csv are as run, and a rerun writes it so itself.
#
# RESULTS (default runs/cost_measure_floor), SEEDS (default 0), OUT (default this folder). The protocol is the
# cost-measure study's: 150k steps per cell, an evaluation every 10k steps x 5 episodes, 50 final episodes
# (deterministic and stochastic), the committed 400k-step PPO sources.
# The committed cells were made by sb3-grcpo 0.1.0 (their manifest.json), whose cross-fitted update applied PCPO's
# test on each update; a run of this script trains this version's update in a new results folder.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
cd "$HERE/../../../.."
RESULTS="${RESULTS:-runs/cost_measure_floor}"
OUT="$(mkdir -p "${OUT:-$HERE}" && cd "${OUT:-$HERE}" && pwd)"
PART="${PART:-all}"
S=(python -m sb3_grcpo.experiments)
R=(--results-dir "$RESULTS" --eval-freq 10000 --eval-episodes 5 --workers 1 --budget 150000 --arms grpcpo grpcpo_rate)
if [[ "$PART" == all ]]; then
  mkdir -p "$RESULTS"
  [ -f "$RESULTS/manifest.json" ] || "${S[@]}" adopt --from benchmarks/results/evaluation/cells --results-dir "$RESULTS"
  for seed in ${SEEDS:-0}; do
    "${S[@]}" measure --robots Hopper --variants ShortLeg --seeds "$seed" "${R[@]}"
    "${S[@]}" measure --robots Walker2d --variants LongLeg --seeds "$seed" "${R[@]}"
  done
fi
if [[ "$PART" != report ]]; then
  bash benchmarks/snapshot_cells.sh "$RESULTS" "$OUT/cells"
fi
"${S[@]}" report --results-dir "$OUT/cells" --out "$OUT/report"
