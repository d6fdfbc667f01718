#!/usr/bin/env bash
# The committed evaluation, from empty results folders, in one ordered run (see COMMANDS.md).
#
#   bash benchmarks/results/evaluation/reproduce.sh               # everything
#   PART=paper bash benchmarks/results/evaluation/reproduce.sh    # only part 2 (the paper's budget)
#   RESULTS=/scratch/evaluation WORKERS=2 bash benchmarks/results/evaluation/reproduce.sh
#
# Part 1 (RESULTS, default runs/evaluation): Hopper and Walker2d with 400k-step sources, 150k steps per cell,
#   PCPO and GRPCPO in the paper's episode form (the first committed evaluation).
# Part 2 (RESULTS_PAPER, default runs/eval_paper): the paper's 1M-step sources for Ant, HalfCheetah and
#   Walker2d, 300k steps per cell, the package's rate measure and the paper's episode form side by side;
#   2e (RESULTS_ANT_ZOO, default runs/ant_zoo_defaults): an Ant source with the RL Zoo's PPO settings, beside the paper's;
#   2f (RESULTS_HALFCHEETAH_ZOO, default runs/halfcheetah_zoo_settings): the same for HalfCheetah (the zoo's tuned entry).
# WORKERS: local Optuna workers per stage; default 1 (part 1 ran with 1, part 2 with 2).
# OUT:     where the snapshots (OUT/cells, OUT/cells_paper_budget, ...) and the reports go; default this folder.
# PART:    all (default), 1, paper (2, with 2e and 2f), ant_zoo (only 2e), halfcheetah_zoo (only 2f), or report (only
#          the snapshots and the reports).
# Relative paths are taken from the repository root. Each stage's wall time is appended to
# OUT/stage_times.log (a resumed stage logs the time of that run).
#
# Every stage resumes: finished cells are skipped, so rerunning the script after a stop goes on where it
# stopped, and a second copy started beside it with the same RESULTS joins the same Optuna studies (the cell
# locks keep two processes off one cell).
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cd "$HERE/../../.."
RESULTS="${RESULTS:-runs/evaluation}"
RESULTS_PAPER="${RESULTS_PAPER:-runs/eval_paper}"
RESULTS_ANT_ZOO="${RESULTS_ANT_ZOO:-runs/ant_zoo_defaults}"
WORKERS="${WORKERS:-1}"
PART="${PART:-all}"
OUT="$(mkdir -p "${OUT:-$HERE}" && cd "${OUT:-$HERE}" && pwd)"
S=(python -m sb3_grcpo.experiments)

stage() {  # stage NAME ARGS...: run one sb3-grcpo stage and log its wall time
  local name="$1" start=$SECONDS
  shift
  "${S[@]}" "$@"
  echo "$(date -u +%FT%TZ) ${name}: $((SECONDS - start)) s" >>"$OUT/stage_times.log"
}

snapshot() {  # snapshot RESULTS DEST: every finished cell's small files and the sources' models
  mkdir -p "$2"
  cp "$1/manifest.json" "$2/"
  (
    cd "$1"
    # only cells with a result (written last): a cell stopped midway has an eval.csv but is not finished
    for kind in source zero-shot train; do  # the kinds of cells the folder has so far (a stage may not have run)
      if [[ -d "$kind" ]]; then find "$kind" -name result.json -printf '%h\0'; fi
    done | xargs -0 -r -I{} \
      find {} -maxdepth 1 -type f \( -name result.json -o -name eval.csv -o -name train_episodes.csv \
      -o -name vecnormalize.pkl -o -path 'source/*/model.zip' \) -print0
  ) | (cd "$1" && xargs -0 -r cp --parents -t "$2")
  python -m sb3_grcpo.experiments.files compress "$2"  # the CSV files as eval.csv.gz ..., which the report reads
}

if [[ "$PART" == all || "$PART" == 1 ]]; then
  R=(--results-dir "$RESULTS" --eval-freq 10000 --eval-episodes 5 --workers "$WORKERS")
  PAPER_FORM=(--methods ppo pcpo grpcpo)
  # 1a. Hopper: the PPO source on the stock body, Table I, the comparison over 5 seeds, the ablations over 3.
  stage "1 Hopper source" source --robots Hopper --seeds 0 --budget 400000 "${R[@]}"
  stage "1 Hopper Table I" zero-shot --robots Hopper --variants ShortLeg LongLeg "${R[@]}"
  stage "1 Hopper compare" compare --robots Hopper --variants LongLeg ShortLeg --seeds 0 1 2 3 4 "${PAPER_FORM[@]}" \
    --budget 150000 "${R[@]}"
  stage "1 Hopper ablate" ablate --robots Hopper --variants LongLeg --seeds 0 1 2 --budget 150000 "${R[@]}"
  # 1b. Walker2d, same protocol: the source, Table I, the comparison over 3 seeds.
  stage "1 Walker2d source" source --robots Walker2d --seeds 0 --budget 400000 "${R[@]}"
  stage "1 Walker2d Table I" zero-shot --robots Walker2d --variants ShortLeg LongLeg "${R[@]}"
  stage "1 Walker2d compare" compare --robots Walker2d --variants LongLeg ShortLeg --seeds 0 1 2 "${PAPER_FORM[@]}" \
    --budget 150000 "${R[@]}"
fi

if [[ "$PART" == all || "$PART" == 2 || "$PART" == paper ]]; then
  P=(--results-dir "$RESULTS_PAPER" --eval-freq 25000 --eval-episodes 5 --workers "$WORKERS")
  # PPO and PCPO from scratch, GRPCPO with the default (rate) measure and with the paper's episode form
  METHODS=(--methods ppo pcpo_rate grpcpo_rate grpcpo)
  # 2a. The sources at the paper's 1M PPO steps, Table I on all their bodies.
  stage "2 sources" source --robots Ant HalfCheetah Walker2d --seeds 0 --budget 1000000 "${P[@]}"
  stage "2 Table I" zero-shot --robots Ant HalfCheetah Walker2d --variants ShortLeg LongLeg "${P[@]}"
  # 2b. Ant and HalfCheetah, 300k steps per cell, seed by seed: the comparison, then PCPO from the source at
  #     the reference quantile (rate measure; it takes its limit from the seed's grpcpo_rate cell).
  for seed in 0 1 2; do
    stage "2 Ant/HalfCheetah compare seed $seed" compare --robots Ant HalfCheetah --variants ShortLeg LongLeg \
      --seeds "$seed" "${METHODS[@]}" --budget 300000 "${P[@]}"
    stage "2 Ant/HalfCheetah quantile seed $seed" measure --robots Ant HalfCheetah --variants ShortLeg LongLeg \
      --seeds "$seed" --arms pcpo_source_quantile_rate --budget 300000 "${P[@]}"
  done
  # 2c. The ablations on AntLongLeg (the paper's testbed), every arm the runner has, 3 seeds.
  stage "2 Ant ablate" ablate --robots Ant --variants LongLeg --seeds 0 1 2 --budget 300000 "${P[@]}"
  # 2d. Walker2d's comparison again, on the 1M-step source.
  stage "2 Walker2d compare" compare --robots Walker2d --variants LongLeg ShortLeg --seeds 0 1 2 "${METHODS[@]}" \
    --budget 300000 "${P[@]}"
fi

if [[ "$PART" == all || "$PART" == 2 || "$PART" == paper || "$PART" == ant_zoo ]]; then
  # 2e. Beside the paper's settings, not instead of them: the paper's PPO settings give no walking Ant source
  #     (2a), the RL Zoo's Ant-v4 PPO entry (SB3's defaults: [64, 64] networks, GAE lambda 0.95) does. Its own
  #     results folder (the override is recorded in its manifest and applies to PPO from scratch there too);
  #     an evaluation every 50k steps.
  Z=(--results-dir "$RESULTS_ANT_ZOO" --eval-freq 50000 --eval-episodes 5 --workers "$WORKERS"
    --override ppo:gae_lambda=0.95 --override "ppo:policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]))")
  stage "2e Ant source, zoo settings" source --robots Ant --seeds 0 --budget 1000000 "${Z[@]}"
  stage "2e Ant Table I, zoo settings" zero-shot --robots Ant --variants ShortLeg LongLeg "${Z[@]}"
  for seed in 0 1 2; do
    stage "2e Ant compare seed $seed, zoo settings" compare --robots Ant --variants ShortLeg LongLeg --seeds "$seed" \
      --methods ppo grpcpo_rate grpcpo --budget 300000 "${Z[@]}"
  done
  # The ablations on AntLongLeg again, on this source (from the paper-settings source no arm walks).
  stage "2e Ant ablate, zoo settings" ablate --robots Ant --variants LongLeg --seeds 0 1 2 --budget 300000 "${Z[@]}"
fi

# 2f. HalfCheetah: the paper's PPO settings give a source that runs on its back (2a), so GRPCPO's relative limit
#     keeps it there. The RL Zoo's tuned HalfCheetah-v4 PPO entry, verbatim, in its own results folder (recorded in
#     its manifest; PPO from scratch there uses it too): the test with a source that may run upright.
RESULTS_HALFCHEETAH_ZOO="${RESULTS_HALFCHEETAH_ZOO:-runs/halfcheetah_zoo_settings}"
if [[ "$PART" == all || "$PART" == 2 || "$PART" == paper || "$PART" == halfcheetah_zoo ]]; then
  HC_POLICY="dict(log_std_init=-2, ortho_init=False, activation_fn=nn.ReLU, net_arch=dict(pi=[256, 256], vf=[256, 256]))"
  H=(--results-dir "$RESULTS_HALFCHEETAH_ZOO" --eval-freq 25000 --eval-episodes 5 --workers "$WORKERS"
    --override ppo:n_steps=512 --override ppo:batch_size=64 --override ppo:gamma=0.98
    --override ppo:learning_rate=2.0633e-05 --override ppo:ent_coef=0.000401762 --override ppo:clip_range=0.1
    --override ppo:n_epochs=20 --override ppo:gae_lambda=0.92 --override ppo:max_grad_norm=0.8
    --override ppo:vf_coef=0.58096 --override "ppo:policy_kwargs=$HC_POLICY")
  stage "2f HalfCheetah source, zoo settings" source --robots HalfCheetah --seeds 0 --budget 1000000 "${H[@]}"
  stage "2f HalfCheetah Table I, zoo settings" zero-shot --robots HalfCheetah --variants ShortLeg LongLeg "${H[@]}"
  for seed in 0 1 2; do
    stage "2f HalfCheetah compare seed $seed, zoo settings" compare --robots HalfCheetah --variants ShortLeg LongLeg \
      --seeds "$seed" --methods ppo grpcpo_rate grpcpo --budget 300000 "${H[@]}"
    stage "2f HalfCheetah quantile seed $seed, zoo settings" measure --robots HalfCheetah --variants ShortLeg LongLeg \
      --seeds "$seed" --arms pcpo_source_quantile_rate --budget 300000 "${H[@]}"
  done
fi

# 3. The snapshots: every finished cell's result.json, eval.csv, train_episodes.csv, vecnormalize.pkl, the
#    sources' model.zip and the manifest.
[[ -d "$RESULTS" ]] && snapshot "$RESULTS" "$OUT/cells"
[[ -d "$RESULTS_PAPER" ]] && snapshot "$RESULTS_PAPER" "$OUT/cells_paper_budget"
[[ -d "$RESULTS_ANT_ZOO" ]] && snapshot "$RESULTS_ANT_ZOO" "$OUT/cells_ant_zoo_settings"
[[ -d "$RESULTS_HALFCHEETAH_ZOO" ]] && snapshot "$RESULTS_HALFCHEETAH_ZOO" "$OUT/cells_halfcheetah_zoo_settings"

# 4. The reports, from the snapshots alone: part 1's in this folder, part 2's in paper_budget/, and both together
#    in combined/ (Hopper from part 1; Ant, HalfCheetah and Walker2d from part 2: a robot's cells come from the last
#    folder that holds one of them).
[[ -d "$OUT/cells" ]] && "${S[@]}" report --results-dir "$OUT/cells" --out "$OUT"
if [[ -d "$OUT/cells_paper_budget" ]]; then
  "${S[@]}" report --results-dir "$OUT/cells_paper_budget" --out "$OUT/paper_budget"
  "${S[@]}" report --results-dir "$OUT/cells" --add-results-dir "$OUT/cells_paper_budget" --out "$OUT/combined"
fi
if [[ -d "$OUT/cells_ant_zoo_settings" ]]; then
  "${S[@]}" report --results-dir "$OUT/cells_ant_zoo_settings" --out "$OUT/ant_zoo_settings"
fi
if [[ -d "$OUT/cells_halfcheetah_zoo_settings" ]]; then
  "${S[@]}" report --results-dir "$OUT/cells_halfcheetah_zoo_settings" --out "$OUT/halfcheetah_zoo_settings"
fi
