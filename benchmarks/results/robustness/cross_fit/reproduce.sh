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
# the stage's: trpo pcpo_rate_in_sample pcpo_rate). The committed cells of the candidate arms measured beside them
# (pcpo_rate_cross_fit_test and pcpo_rate_confident on seed 0, pcpo_rate_every_violation on seeds 0-3) were made with
# options this version no longer has: pcpo_rate is now what pcpo_rate_every_violation was.
# The committed cells were made by sb3-grcpo 0.1.0 (their manifest.json), whose cross-fitted update applied PCPO's
# test on each update; a run of this script trains this version's update in a new results folder.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
cd "$HERE/../../../.."
RESULTS="${RESULTS:-runs/robustness_xf}"
PART="${PART:-all}"
S=(python -m sb3_grcpo.experiments)
if [[ "$PART" == all ]]; then
  # shellcheck disable=SC2086
  "${S[@]}" robust --robots Hopper --variants LongLeg --seeds ${SEEDS:-0 1 2 3} --budget 250000 \
    --workers "${WORKERS:-1}" --results-dir "$RESULTS" ${ARMS:+--arms $ARMS}
fi
if [[ "$PART" != report ]]; then  # the cells finished so far, progress.csv included (the constraint's activity)
  bash benchmarks/snapshot_cells.sh "$RESULTS" "$HERE/cells"
fi
"${S[@]}" report --results-dir "$HERE/cells" --out "$HERE/report"
python benchmarks/constraint_activity.py --results-dir cross_fit="$HERE/cells" --results "$HERE/activity"
