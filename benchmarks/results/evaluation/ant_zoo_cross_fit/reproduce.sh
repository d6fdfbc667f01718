#!/usr/bin/env bash
# The zoo-settings AntLongLeg comparison rerun with the cross-fitted projection test (PCPO's test on each
# update), the rollout reference and the bootstrapped cost-critic warm start: GRPCPO's rate and episode forms and PCPO from the
# source at the reference quantile (both measures), 300k steps, seeds 0-2, from the committed zoo-settings Ant source
# (`../cells_ant_zoo_settings/source`, 1M steps; its zero-shot cells come along, so the source is not retrained).
# The cells it replaces: `../cells_ant_zoo_settings/train/AntLongLeg-v4` (report `../ant_zoo_settings`).
#
#   bash benchmarks/results/evaluation/ant_zoo_cross_fit/reproduce.sh          # run (or resume), snapshot, report
#   PART=snapshot bash ...reproduce.sh   # snapshot the cells finished so far (while workers run), then report
#   PART=report bash ...reproduce.sh     # only the snapshot's report
#
#   RESULTS=runs/ant_zoo_ev OUT=benchmarks/results/evaluation/ant_zoo_every_violation bash ...reproduce.sh
#       # the same cells with this version's update, beside the committed ones
#
# RESULTS: the results folder (default runs/ant_zoo_xf); SEEDS (default "0 1 2"); WORKERS (default 1); OUT (where the
# snapshot and report go; default this folder). A second copy
# started beside the first with the same RESULTS shares the work (the cell locks keep two processes off one cell).
# The committed cells were made by sb3-grcpo 0.1.0 (their manifest.json), whose cross-fitted update applied PCPO's
# test on each update; a run of this script trains this version's update in a new results folder.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
cd "$HERE/../../../.."
RESULTS="${RESULTS:-runs/ant_zoo_xf}"
PART="${PART:-all}"
OUT="$(mkdir -p "${OUT:-$HERE}" && cd "${OUT:-$HERE}" && pwd)"
OLD="$HERE/../cells_ant_zoo_settings"
S=(python -m sb3_grcpo.experiments)
Z=(--results-dir "$RESULTS" --eval-freq 50000 --eval-episodes 5 --workers "${WORKERS:-1}"
  --override ppo:gae_lambda=0.95 --override "ppo:policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]))")
if [[ "$PART" == all ]]; then
  if [[ ! -f "$RESULTS/manifest.json" ]]; then  # the committed source and its zero-shot cells, not retrained
    mkdir -p "$RESULTS"
    "${S[@]}" adopt --from "$OLD" --results-dir "$RESULTS"
  fi
  # shellcheck disable=SC2086
  "${S[@]}" measure --robots Ant --variants LongLeg --seeds ${SEEDS:-0 1 2} --budget 300000 \
    --arms grpcpo_rate grpcpo pcpo_source_quantile_rate pcpo_source_quantile "${Z[@]}"
fi
if [[ "$PART" != report ]]; then  # the cells finished so far, progress.csv included (the constraint's activity)
  bash benchmarks/snapshot_cells.sh "$RESULTS" "$OUT/cells"
fi
"${S[@]}" report --results-dir "$OUT/cells" --out "$OUT/report"
python benchmarks/constraint_activity.py --results-dir in_sample="$OLD" --results-dir cross_fit="$HERE/cells" \
  --results "$HERE/activity"
