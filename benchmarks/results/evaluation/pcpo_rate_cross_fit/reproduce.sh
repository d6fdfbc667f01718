#!/usr/bin/env bash
# PCPO (rate measure) from scratch on HalfCheetah and Walker2d, both bodies, rerun with the cross-fitted projection test
# (PCPO's test on each update; the cells with every violated update projected are options/every_violation): 300k
# steps, seeds 0-2, the paper-budget evaluation's protocol (an evaluation every 25k steps x 5 episodes, 50 final ones,
# deterministic and stochastic). No source is needed. The cells it replaces: the pcpo_rate cells of
# `../cells_paper_budget/train` (made with the in-sample test).
#
#   bash benchmarks/results/evaluation/pcpo_rate_cross_fit/reproduce.sh        # run (or resume), snapshot, report
#   PART=snapshot bash ...reproduce.sh   # snapshot the cells finished so far (while workers run), then report
#   PART=report bash ...reproduce.sh     # only the snapshot's report
#
# RESULTS (default runs/pcpo_rate_xf), SEEDS (default "0 1 2"), WORKERS (default 1), BUDGET (default 300000), OUT (where
# the snapshot and the report go; default this folder). A second copy beside the first with the same RESULTS shares the
# work (the cell locks keep two processes off one cell).
# The committed cells were made by sb3-grcpo 0.1.0 (their manifest.json), whose cross-fitted update applied PCPO's
# test on each update; a run of this script trains this version's update in a new results folder.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
cd "$HERE/../../../.."
RESULTS="${RESULTS:-runs/pcpo_rate_xf}"
OUT="$(mkdir -p "${OUT:-$HERE}" && cd "${OUT:-$HERE}" && pwd)"
PART="${PART:-all}"
OLD="$HERE/../cells_paper_budget"
S=(python -m sb3_grcpo.experiments)
if [[ "$PART" == all ]]; then
  mkdir -p "$RESULTS"
  for seed in ${SEEDS:-0 1 2}; do  # seed by seed, so that every body has seed 0 first
    "${S[@]}" compare --robots HalfCheetah Walker2d --variants ShortLeg LongLeg --seeds "$seed" --methods pcpo_rate \
      --budget "${BUDGET:-300000}" --results-dir "$RESULTS" --eval-freq 25000 --eval-episodes 5 --workers "${WORKERS:-1}"
  done
fi
if [[ "$PART" != report ]]; then  # the cells finished so far, progress.csv included (the constraint's activity)
  bash benchmarks/snapshot_cells.sh "$RESULTS" "$OUT/cells"
fi
"${S[@]}" report --results-dir "$OUT/cells" --out "$OUT/report"
python benchmarks/constraint_activity.py --results-dir in_sample="$OLD" --results-dir cross_fit="$OUT/cells" \
  --results "$OUT/activity"
