"""
How far PCPO's linearised cost predicts the cost change of its own reward step, on the batch it was estimated on
and on independent batches of the same policy.

PCPO decides whether to project by the first-order model ``b + a . d``: ``d`` the TRPO reward step, ``a`` the
cost surrogate's gradient, both estimated on one rollout. When the two estimates share their samples, their
sampling errors are correlated (a tilted step is also a low-reward step), so ``a . d`` on the same batch can be
far from its value under an independent estimate of ``a``. For a trained cell (its ``model.zip`` and
``vecnormalize.pkl``) this script collects K rollouts of the final policy, computes ``a_j`` and ``d_i`` on each,
and compares the in-sample predictions ``a_i . d_i`` with the out-of-sample ones ``a_j . d_i`` (j != i): the mean
of those over j is an unbiased first-order estimate of what step ``d_i`` does to the cost. Beside them, the
cross-fitted prediction PCPO's default makes from rollout i alone (its two halves' cross products).

    python benchmarks/linearization_check.py --rollouts 6 \\
        --cell runs/ant_zoo_defaults/train/AntLongLeg-v4/grpcpo_rate/seed0 \\
        --cell runs/eval_paper/train/HalfCheetahShortLeg-v4/pcpo_rate/seed0 \\
        --results benchmarks/results/evaluation/diagnostics/linearization

Prints a table (per cell: the mean in-sample and out-of-sample predicted cost change of the reward step, the
measured cost of the rollouts and the mean b the run logged) and writes ``linearization.csv`` (one row per cell)
and ``predictions.csv`` (one row per pair i, j) and ``predictions.png`` under ``--results``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import torch as th
from stable_baselines3.common.callbacks import CallbackList

import sb3_grcpo  # noqa: F401  (registers the environments)
from sb3_grcpo import GRPCPO, PCPO
from sb3_grcpo.common.projection import solve_fisher_system, trpo_step_size
from sb3_grcpo.evaluation import make_eval_env
from sb3_grcpo.experiments.files import read_progress, save_figure
from sb3_grcpo.experiments.report.activity import constraint_activity


def load_cell(cell: Path, seed: int) -> PCPO:
    """The final model of a training cell on its env, with the cell's observation statistics frozen.

    :param cell: a ``train/<env>/<method>/seed<k>`` folder with ``result.json``, ``model.zip`` and ``vecnormalize.pkl``
    :param seed: seed of the env and of the policy's sampling
    :raises FileNotFoundError: naming the missing file
    """
    for name in ("result.json", "model.zip", "vecnormalize.pkl"):
        if not (cell / name).is_file():
            raise FileNotFoundError(f"{cell / name} is missing: pass a finished training cell that kept its model.")
    result = json.loads((cell / "result.json").read_text())
    algo = GRPCPO if result.get("algo") == "grpcpo" else PCPO
    # frozen statistics, rewards normalised as in training (the critics' targets)
    venv = make_eval_env(result["env"], seed, normalization=cell / "vecnormalize.pkl", norm_reward=True)
    model = algo.load(cell / "model.zip", env=venv, device="cpu")
    model.set_random_seed(seed)
    return model


def reward_steps_and_cost_gradients(
    model: PCPO, n_rollouts: int
) -> tuple[list[th.Tensor], list[th.Tensor], list[float], list[float]]:
    """On each of ``n_rollouts`` fresh rollouts of the model's policy (which is not changed): the TRPO reward step
    ``d = sqrt(2 delta / g.x) x`` with ``x = H^-1 g``, the cost surrogate gradient ``a``, the measured cost, and
    the cross-fitted prediction of ``a . d`` from that rollout alone (its two halves, as PCPO's default decides).
    """
    model.projection_estimate = "cross_fit"  # the halves' gradients, whatever the cell trained with
    model.learn(0)  # SB3's own set-up of a run (a fresh reset of the env, the logger), no update
    callback = CallbackList([])
    callback.init_callback(model)
    steps, cost_gradients, costs, cross_fitted = [], [], [], []
    for _ in range(n_rollouts):
        model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)
        data = next(model.rollout_buffer.get(batch_size=None))
        terms = model.policy_gradients(data)
        x = solve_fisher_system(terms.hvp, terms.g, max_iter=model.cg_max_steps)
        step_size = trpo_step_size(x, terms.g, model.target_kl)
        steps.append((step_size * x).detach())
        cost_gradients.append(terms.a.detach())
        estimates, _ = model.constraint_estimates(terms, x, terms.a, 1.0)
        cross_fitted.append(step_size * estimates.r)
        costs.append(model.cost_measurement().value)
    return steps, cost_gradients, costs, cross_fitted


def check_cell(cell: Path, n_rollouts: int, seed: int) -> tuple[dict[str, float | str], pd.DataFrame]:
    """One cell's summary row and its pairs (i: the batch of the step, j: the batch of the cost gradient)."""
    model = load_cell(cell, seed)
    steps, cost_gradients, costs, cross_fitted = reward_steps_and_cost_gradients(model, n_rollouts)
    pairs = pd.DataFrame(
        [
            {"step_batch": i, "gradient_batch": j, "predicted_cost_change": float(th.dot(cost_gradients[j], steps[i]))}
            for i in range(n_rollouts)
            for j in range(n_rollouts)
        ]
    )
    same = pairs.step_batch == pairs.gradient_batch
    in_sample = pairs[same].predicted_cost_change
    out_of_sample = pairs[~same].groupby("step_batch").predicted_cost_change.mean()
    progress = read_progress(cell)
    logged_b = progress["train/b"].dropna() if "train/b" in progress else pd.Series(dtype=float)
    violated = logged_b > 0
    activity = constraint_activity(progress) if logged_b.size else {"violated_updates": 0, "violated_unprojected": 0}
    row: dict[str, float | str] = {
        "cell": str(cell),
        "cost_measure": model.cost_measure,
        "rollouts": n_rollouts,
        "measured_cost_mean": float(np.mean(costs)),
        "measured_cost_std": float(np.std(costs)),
        "in_sample_mean": float(in_sample.mean()),
        "in_sample_std": float(in_sample.std()),
        "out_of_sample_mean": float(out_of_sample.mean()),
        "out_of_sample_std": float(out_of_sample.std()),
        "cross_fitted_mean": float(np.mean(cross_fitted)),
        "cross_fitted_std": float(np.std(cross_fitted, ddof=1)),
        "logged_b_mean_when_violated": float(logged_b[violated].mean()) if violated.any() else float("nan"),
        "logged_violated_updates": int(activity["violated_updates"]),
        "logged_violated_unprojected": int(activity["violated_unprojected"]),
    }
    pairs.insert(0, "cell", str(cell))
    return row, pairs


def plot_predictions(pairs: pd.DataFrame, path: Path) -> None:
    """Per cell, the in-sample predictions ``a_i . d_i`` beside the out-of-sample means over j of ``a_j . d_i``."""
    cells = list(dict.fromkeys(pairs.cell))
    fig, ax = plt.subplots(figsize=(1.6 * len(cells) + 2, 5))
    for k, cell in enumerate(cells):
        own = pairs[pairs.cell == cell]
        same = own.step_batch == own.gradient_batch
        ax.scatter(np.full(same.sum(), k - 0.12), own[same].predicted_cost_change, color="tab:red", s=14)
        out = own[~same].groupby("step_batch").predicted_cost_change.mean()
        ax.scatter(np.full(len(out), k + 0.12), out, color="tab:blue", s=14)
    ax.scatter([], [], color="tab:red", label="same batch: a_i . d_i")
    ax.scatter([], [], color="tab:blue", label="other batches: mean over j of a_j . d_i")
    ax.axhline(0.0, color="grey", lw=0.8)
    labels = [f"{Path(c).parts[-5]}\n" + "/".join(Path(c).parts[-3:]) if len(Path(c).parts) >= 5 else c for c in cells]
    ax.set_xticks(range(len(cells)), labels, rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("predicted change of the measured cost\nby the reward step (per step)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[1], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--cell", action="append", required=True, type=Path, help="a finished training cell (repeatable)")
    parser.add_argument("--rollouts", type=int, default=6, help="rollouts of n_steps per cell; default 6")
    parser.add_argument("--seed", type=int, default=0, help="seed of the envs and the sampling; default 0")
    parser.add_argument("--results", type=Path, required=True, help="folder for linearization.csv and predictions.csv")
    args = parser.parse_args()
    if args.rollouts < 2:
        parser.error(f"--rollouts must be >= 2 (out-of-sample needs a second batch), got {args.rollouts}.")
    th.set_num_threads(1)

    rows, pairs = [], []
    for cell in args.cell:
        row, cell_pairs = check_cell(cell, args.rollouts, args.seed)
        rows.append(row)
        pairs.append(cell_pairs)
    summary = pd.DataFrame(rows)
    args.results.mkdir(parents=True, exist_ok=True)
    summary.to_csv(args.results / "linearization.csv", index=False)
    all_pairs = pd.concat(pairs)
    all_pairs.to_csv(args.results / "predictions.csv", index=False)
    plot_predictions(all_pairs, args.results / "predictions.png")
    print(summary.to_markdown(index=False, floatfmt=".4f"))


if __name__ == "__main__":
    main()
