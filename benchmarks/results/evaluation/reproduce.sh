#!/usr/bin/env bash
# The committed evaluation, from an empty results folder, in one ordered run (see COMMANDS.md).
#
#   bash benchmarks/results/evaluation/reproduce.sh
#   RESULTS=/scratch/evaluation WORKERS=2 bash benchmarks/results/evaluation/reproduce.sh
#
# RESULTS: the results folder (cells, models, manifest, Optuna journal); default runs/evaluation.
# WORKERS: local Optuna workers per stage; default 1 (the committed run).
# OUT:     where the cells' snapshot (OUT/cells) and the report go; default this folder.
# Relative paths are taken from the repository root.
#
# Every stage resumes: finished cells are skipped, so rerunning the script after a stop goes on where it
# stopped, and a second copy started beside it with the same RESULTS joins the same Optuna studies (the cell
# locks keep two processes off one cell).
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cd "$HERE/../../.."
RESULTS="${RESULTS:-runs/evaluation}"
WORKERS="${WORKERS:-1}"
OUT="$(mkdir -p "${OUT:-$HERE}" && cd "${OUT:-$HERE}" && pwd)"
SOURCE_BUDGET=400000
BUDGET=150000
S=(python -m sb3_grcpo.experiments)
R=(--results-dir "$RESULTS" --eval-freq 10000 --eval-episodes 5 --workers "$WORKERS")

# 1. Hopper: the PPO source on the stock body, Table I, the comparison over 5 seeds, the ablations over 3.
"${S[@]}" source --robots Hopper --seeds 0 --budget "$SOURCE_BUDGET" "${R[@]}"
"${S[@]}" zero-shot --robots Hopper --variants ShortLeg LongLeg "${R[@]}"
"${S[@]}" compare --robots Hopper --variants LongLeg ShortLeg --seeds 0 1 2 3 4 --budget "$BUDGET" "${R[@]}"
"${S[@]}" ablate --robots Hopper --variants LongLeg --seeds 0 1 2 --budget "$BUDGET" "${R[@]}"
# 2. Walker2d, same protocol: the source, Table I, the comparison over 3 seeds.
"${S[@]}" source --robots Walker2d --seeds 0 --budget "$SOURCE_BUDGET" "${R[@]}"
"${S[@]}" zero-shot --robots Walker2d --variants ShortLeg LongLeg "${R[@]}"
"${S[@]}" compare --robots Walker2d --variants LongLeg ShortLeg --seeds 0 1 2 --budget "$BUDGET" "${R[@]}"

# 3. The snapshot: every finished cell's small files and the sources' models (what the transfer methods load).
mkdir -p "$OUT/cells"
cp "$RESULTS/manifest.json" "$OUT/cells/"
(
  cd "$RESULTS"
  find source zero-shot train -type f \( -name result.json -o -name eval.csv -o -name train_episodes.csv \
    -o -name vecnormalize.pkl -o -path 'source/*/model.zip' \) -print0
) | (cd "$RESULTS" && xargs -0 cp --parents -t "$OUT/cells")

# 4. The report, from the snapshot alone.
"${S[@]}" report --results-dir "$OUT/cells" --out "$OUT"
