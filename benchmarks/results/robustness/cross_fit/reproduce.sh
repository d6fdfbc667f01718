#!/usr/bin/env bash
# PCPO's robustness across seeds with the cross-fitted projection test, beside the same PCPO with the
# test in sample and the unconstrained TRPO: HopperLongLeg-v4, 250k steps, seeds 0-3, the runner's `robust` stage
# (arms trpo, pcpo_rate_in_sample, pcpo_rate; settings hyperparams/pcpo.yml). Resumable: a finished cell is skipped.
#
#   bash benchmarks/results/robustness/cross_fit/reproduce.sh            # run (or resume), snapshot, report
#   PART=snapshot bash ...reproduce.sh   # snapshot the cells finished so far (while workers run), then report
#   PART=report bash ...reproduce.sh     # only the snapshot's report
#
# RESULTS: the results folder (default runs/robustness_xf); SEEDS (default "0 1 2 3"); WORKERS (default 1); ARMS (default
# the stage's: trpo pcpo_rate_in_sample pcpo_rate). The two candidate arms measured beside them (seed 0 so far):
#   ARMS="pcpo_rate_cross_fit_test pcpo_rate_confident" SEEDS=0 bash ...reproduce.sh
#   ARMS="pcpo_rate_every_violation" bash ...reproduce.sh   # today's default (every violated update projected)
# The arm pcpo_rate is PCPO's test on each update, the default these cells were made with; the folder's commands pass
# it (EARLIER) so that it resumes, and pcpo_rate_every_violation sets today's default as its own switch.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
cd "$HERE/../../../.."
RESULTS="${RESULTS:-runs/robustness_xf}"
PART="${PART:-all}"
S=(python -m sb3_grcpo.experiments)
source benchmarks/earlier_update.sh  # EARLIER: the overrides of the update these cells were made with (UPDATE=current: none)
if [[ "$PART" == all ]]; then
  # shellcheck disable=SC2086
  "${S[@]}" robust --robots Hopper --variants LongLeg --seeds ${SEEDS:-0 1 2 3} --budget 250000 \
    --workers "${WORKERS:-1}" --results-dir "$RESULTS" "${EARLIER[@]}" ${ARMS:+--arms $ARMS}
fi
if [[ "$PART" != report ]]; then  # the cells finished so far, progress.csv included (the constraint's activity)
  bash benchmarks/snapshot_cells.sh "$RESULTS" "$HERE/cells"
fi
"${S[@]}" report --results-dir "$HERE/cells" --out "$HERE/report"
python benchmarks/constraint_activity.py --results-dir cross_fit="$HERE/cells" --results "$HERE/activity"
