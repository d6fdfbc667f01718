#!/usr/bin/env bash
# Two of PCPO's options against the default on Walker2dLongLeg (PCPO rate from scratch, seed 0, 300k steps, the
# protocol of ../reproduce.sh): the KL cap of a projected step at 2 x target_kl instead of 5 x
# (`max_projection_kl=0.02`), and every violated update projected (`project_every_violation=True`). Each in its own
# results folder (the manifest records the override); the default's cell is ../cells.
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
for option in "max_projection_kl_2x pcpo:max_projection_kl=0.02" "every_violation pcpo:project_every_violation=True"; do
  read -r name override <<<"$option"
  [[ " ${OPTIONS:-max_projection_kl_2x every_violation} " == *" $name "* ]] || continue
  results="runs/w2d_option_$name"
  if [[ "$PART" == all ]]; then
    "${S[@]}" compare --robots ${ROBOTS:-Walker2d} --variants ${VARIANTS:-LongLeg} --seeds ${SEEDS:-0} --methods pcpo_rate --budget 300000 \
      --results-dir "$results" --eval-freq 25000 --eval-episodes 5 --workers 1 --override "$override"
    bash benchmarks/snapshot_cells.sh "$results" "$HERE/$name/cells"
  fi
  "${S[@]}" report --results-dir "$HERE/$name/cells" --out "$HERE/$name/report"
done
