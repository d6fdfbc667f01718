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
# Each option's overrides, with the default of its day for the rest (PCPO's test on each update, which the 2x cap's
# cells were made with; every_violation sets today's default itself), so that the folders resume.
for option in "max_projection_kl_2x pcpo:max_projection_kl=0.02 pcpo:project_every_violation=False" \
  "every_violation pcpo:project_every_violation=True"; do
  read -r name overrides <<<"$option"
  args=(--override grpcpo:project_every_violation=False)
  for override in $overrides; do args+=(--override "$override"); done
  [[ " ${OPTIONS:-max_projection_kl_2x every_violation} " == *" $name "* ]] || continue
  results="runs/w2d_option_$name"
  if [[ "$PART" == all ]]; then
    "${S[@]}" compare --robots ${ROBOTS:-Walker2d} --variants ${VARIANTS:-LongLeg} --seeds ${SEEDS:-0} --methods pcpo_rate --budget 300000 \
      --results-dir "$results" --eval-freq 25000 --eval-episodes 5 --workers 1 "${args[@]}"
    bash benchmarks/snapshot_cells.sh "$results" "$HERE/$name/cells"
  fi
  "${S[@]}" report --results-dir "$HERE/$name/cells" --out "$HERE/$name/report"
done
