#!/usr/bin/env bash
# Two of PCPO's options against PCPO's test on the cross-fitted products (the default when they were made) on
# Walker2dLongLeg (PCPO rate from scratch, seed 0, 300k steps, the protocol of ../reproduce.sh): the KL cap of a
# projected step at 2 x target_kl instead of 5 x (`max_projection_kl=0.02`), and every violated update projected
# (`project_every_violation=True`, today's default; its folder holds all 12 cells of ../reproduce.sh). Each in its own
# results folder (the manifest records the override); PCPO's test's cells are ../cells.
#
#   bash benchmarks/results/evaluation/pcpo_rate_cross_fit/options/reproduce.sh     # run (or resume), snapshot, report
#   PART=report bash ...options/reproduce.sh                                          # only the snapshots' reports
#   OPTIONS=every_violation ROBOTS=HalfCheetah VARIANTS=LongLeg SEEDS=0 bash ...options/reproduce.sh
#       # one option on other cells (they join the option's results folder and its snapshot); two such commands at
#       # once share the folder (the cell locks keep them apart)
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
cd "$HERE/../../../../.."
PART="${PART:-all}"
S=(python -m sb3_grcpo.experiments)
# Each option's overrides. The committed cells were made by sb3-grcpo 0.1.0 (their manifest.json): the 2x cap's with
# PCPO's test on each update, every_violation's with every violated update projected, which this version's update
# does itself (so its folder trains today's pcpo_rate); a run trains this version's update in a new results folder.
for option in "max_projection_kl_2x pcpo:max_projection_kl=0.02" "every_violation"; do
  read -r name overrides <<<"$option"
  args=()
  for override in $overrides; do args+=(--override "$override"); done
  [[ " ${OPTIONS:-max_projection_kl_2x every_violation} " == *" $name "* ]] || continue
  results="runs/w2d_option_$name"
  if [[ "$PART" == all ]]; then
    "${S[@]}" compare --robots ${ROBOTS:-Walker2d} --variants ${VARIANTS:-LongLeg} --seeds ${SEEDS:-0} --methods pcpo_rate --budget 300000 \
      --results-dir "$results" --eval-freq 25000 --eval-episodes 5 --workers 1 ${args[@]+"${args[@]}"}
    bash benchmarks/snapshot_cells.sh "$results" "$HERE/$name/cells"
  fi
  "${S[@]}" report --results-dir "$HERE/$name/cells" --out "$HERE/$name/report"
done
