#!/usr/bin/env bash
# The snapshot of a results folder that a study commits: its manifest and every finished training cell's small files
# (result.json, eval.csv, train_episodes.csv, and progress.csv for the constraint's activity), not the models. The CSV
# files are stored gzip-compressed (eval.csv.gz ...: no name, no time, so the same cell gives the same bytes), which
# the report reads as they are.
#
#   bash benchmarks/snapshot_cells.sh RESULTS DEST     # e.g. runs/robustness_xf benchmarks/results/robustness/cross_fit/cells
#
# A cell is finished when its result.json exists (written last), so a snapshot taken while workers run is consistent.
set -euo pipefail
RESULTS="$1"
DEST="$(mkdir -p "$2" && cd "$2" && pwd)"
cp "$RESULTS/manifest.json" "$DEST/"
(cd "$RESULTS" && find train -name result.json -printf '%h\n' | while read -r cell; do
  mkdir -p "$DEST/$cell"
  cp "$cell"/{result.json,eval.csv,train_episodes.csv,progress.csv} "$DEST/$cell/"
done)
python -m sb3_grcpo.experiments.files compress "$DEST"
