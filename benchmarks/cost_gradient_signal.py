"""
How much of the cost gradient that PCPO projects on is signal, as a function of the samples per update and of the
cost advantages' GAE lambda, beside the same split for the reward gradient of the TRPO step.

PCPO's projection moves the policy along ``p = H^-1 a``, ``a`` the cost surrogate's gradient on one rollout. Its
expected effect on the cost is set by the true gradient ``a_bar``; the part of ``a`` that is sampling noise moves
the policy without moving the cost. For a trained cell this script collects K rollouts of the final policy (which
it does not change) and computes on each the cost gradient ``a_j`` and ``p_j = H_j^-1 a_j`` with that rollout's own
Fisher. The matrix ``M_ij = a_i . p_j`` then splits ``s = a' H^-1 a``
(:func:`~sb3_grcpo.common.projection.gradient_signal_and_noise`):

- the mean over independent pairs (rollouts at least two apart) estimates the signal ``a_bar' H^-1 a_bar``;
- the mean of the diagonal (PCPO's in-sample ``s``) is the signal plus the noise of one rollout.

The noise falls as one over the samples, so the signal's share of ``s`` with ``m`` rollouts per update is
``signal / (signal + noise / m)``, and ``noise / signal`` rollouts per update would make it one half. The same
rollouts are scored with each ``--cost-lambda`` (the cost advantages recomputed with it), and the reward gradient
``g`` with the reward's own lambda. In the surrogate's units: a step of the update's KL ``delta`` along the true
gradient changes the surrogate by ``sqrt(2 delta signal)``; along one rollout's estimate, by ``signal sqrt(2 delta
/ s)`` on average.

    python benchmarks/cost_gradient_signal.py --rollouts 24 --cost-lambda 0.97 0.5 \\
        --cell runs/ant_zoo_xf/train/AntLongLeg-v4/grpcpo_rate/seed0 \\
        --cell runs/ant_zoo_xf/train/AntLongLeg-v4/pcpo_source_quantile_rate/seed0 \\
        --results benchmarks/results/evaluation/diagnostics/cost_gradient_signal
    python benchmarks/cost_gradient_signal.py --from-products \\
        --results benchmarks/results/evaluation/diagnostics/cost_gradient_signal   # the table again, from the matrices

Prints a table (per cell, gradient and lambda: the signal with its standard error and one rollout's noise, the
signal's share at 1, 4 and 16 rollouts per update, the rollouts per update for a share of one half, the mean
correlation of two independent rollouts' gradients in the Fisher metric, the surrogate changes above) and writes
it as ``signal.csv`` under ``--results``, with the matrices ``M`` in ``products.csv.xz``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th
from linearization_check import load_cell  # the same frozen cell as the linearization check
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.utils import obs_as_tensor

from sb3_grcpo import PCPO
from sb3_grcpo.common.buffers import compute_gae
from sb3_grcpo.common.projection import gradient_signal_and_noise, solve_fisher_system
from sb3_grcpo.experiments.files import compressed_bytes, write_bytes_atomic


def cost_advantages_with_lambda(model: PCPO, gae_lambda: float) -> th.Tensor:
    """The last rollout's cost advantages recomputed with ``gae_lambda`` (its costs, cost values and episode
    starts as stored, the last observation's cost value from the cost critic), flattened as the buffer's samples.

    :param model: a model right after ``collect_rollouts`` (the buffer not yet read)
    :param gae_lambda: GAE's lambda for the cost
    """
    buffer = model.rollout_buffer
    with th.no_grad():
        last_cost = model.policy.predict_cost_values(obs_as_tensor(model._last_obs, model.device))  # type: ignore[arg-type]
    advantages, _ = compute_gae(
        buffer.costs,
        buffer.cost_values,
        buffer.episode_starts,
        last_cost.cpu().numpy().flatten(),
        np.asarray(model._last_episode_starts, dtype=np.float32),
        buffer.gamma,
        gae_lambda,
    )
    return th.as_tensor(buffer.swap_and_flatten(advantages).flatten(), device=model.device)


def rollout_gradients(
    model: PCPO, n_rollouts: int, cost_lambdas: list[float]
) -> dict[tuple[str, float], list[tuple[th.Tensor, th.Tensor]]]:
    """Each rollout's ``(v_j, H_j^-1 v_j)`` for the cost surrogate's gradient ``a`` with each cost lambda, and for
    the reward surrogate's ``g`` (with the reward's own lambda), keyed by ``(gradient, lambda)``."""
    model.projection_estimate = "in_sample"  # the whole rollout's gradients; the halves are not needed here
    model.learn(0)  # SB3's own set-up of a run (a fresh reset of the env, the logger), no update
    callback = CallbackList([])
    callback.init_callback(model)
    keys = [("cost", lam) for lam in cost_lambdas] + [("reward", model.gae_lambda)]
    pairs: dict[tuple[str, float], list[tuple[th.Tensor, th.Tensor]]] = {key: [] for key in keys}
    for _ in range(n_rollouts):
        model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)
        recomputed = {lam: cost_advantages_with_lambda(model, lam) for lam in cost_lambdas}
        data = next(model.rollout_buffer.get(batch_size=None))
        for lam, advantages in recomputed.items():
            terms = model.policy_gradients(data._replace(cost_advantages=advantages))
            p = solve_fisher_system(terms.hvp, terms.a, max_iter=model.cg_max_steps)
            pairs[("cost", lam)].append((terms.a.detach(), p.detach()))
        x = solve_fisher_system(terms.hvp, terms.g, max_iter=model.cg_max_steps)
        pairs[("reward", model.gae_lambda)].append((terms.g.detach(), x.detach()))
    return pairs


def signal_row(products: np.ndarray, target_kl: float) -> dict[str, float]:
    """The split of ``s`` into signal and one rollout's noise, from the matrix ``M_ij = a_i . p_j``.

    Only pairs of rollouts at least two apart count as independent
    (:func:`~sb3_grcpo.common.projection.gradient_signal_and_noise`): an episode (at most 1,000 steps here) can run
    across the boundary of two consecutive rollouts, never across a whole one.

    :param products: ``M_ij`` of K successive rollouts
    :param target_kl: the update's KL bound delta, for the cost change a step of that KL buys
    """
    n = len(products)
    signal, noise, signal_se = gradient_signal_and_noise(products)
    total = signal + noise
    apart = np.abs(np.subtract.outer(np.arange(n), np.arange(n))) >= 2
    correlation = np.mean(
        [products[i, j] / math.sqrt(products[i, i] * products[j, j]) for i, j in zip(*np.nonzero(apart), strict=True)]
    )
    positive = max(signal, 0.0)

    def share(m: int) -> float:
        return positive / (positive + noise / m)

    return {
        "signal": signal,
        "signal_se": signal_se,
        "noise_one_rollout": noise,
        "share_1": share(1),
        "share_4": share(4),
        "share_16": share(16),
        "rollouts_for_half": noise / signal if signal > 0 else math.inf,
        "correlation": float(correlation),
        # first-order change of the surrogate by a step of KL delta: along the true gradient, along one rollout's
        "change_true_gradient": math.sqrt(2 * target_kl * positive),
        "change_one_rollout": positive * math.sqrt(2 * target_kl / total),
    }


def summarise(matrices: pd.DataFrame) -> pd.DataFrame:
    """One row per cell and lambda from the saved matrices (``products.csv.xz``)."""
    rows = []
    for (cell, gradient, lam), block in matrices.groupby(["cell", "gradient", "lambda"], sort=False):
        products = block.sort_values("rollout")[[str(j) for j in range(len(block))]].to_numpy(dtype=float)
        first = block.iloc[0]
        row = signal_row(products, float(first.target_kl))
        meta = {"cell": cell, "samples_per_rollout": int(first.samples_per_rollout), "gradient": gradient, "lambda": lam}
        rows.append({**meta, **row})
    return pd.DataFrame(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[1], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--cell", action="append", default=[], type=Path, help="a finished training cell (repeatable)")
    parser.add_argument("--rollouts", type=int, default=12, help="rollouts of n_steps per cell; default 12")
    parser.add_argument("--cost-lambda", type=float, nargs="+", default=[0.97], help="cost GAE lambdas; default 0.97")
    parser.add_argument("--seed", type=int, default=0, help="seed of the envs and the sampling; default 0")
    parser.add_argument("--results", type=Path, required=True, help="folder for signal.csv and products.csv.xz")
    parser.add_argument(
        "--from-products", action="store_true", help="rebuild signal.csv from the results' products.csv.xz, collect nothing"
    )
    args = parser.parse_args()
    if args.rollouts < 5:
        parser.error(f"--rollouts must be >= 5 (pairs two apart and their standard error), got {args.rollouts}.")
    if not args.cell and not args.from_products:
        parser.error("pass --cell (repeatable), or --from-products to rebuild the table from saved matrices.")
    th.set_num_threads(1)

    if args.from_products:
        matrices = pd.read_csv(args.results / "products.csv.xz")
    else:
        blocks = []
        for cell in args.cell:
            model = load_cell(cell, args.seed)
            label = "/".join(cell.parts[-3:])
            for (gradient, lam), pairs in rollout_gradients(model, args.rollouts, args.cost_lambda).items():
                products = np.array([[float(th.dot(a_i, p_j)) for _, p_j in pairs] for a_i, _ in pairs])
                block = pd.DataFrame(products, columns=[str(j) for j in range(len(products))])
                meta = {"samples_per_rollout": model.n_steps * model.n_envs, "target_kl": model.target_kl}
                blocks.append(
                    block.assign(cell=label, gradient=gradient, rollout=range(len(products)), **meta, **{"lambda": lam})
                )
            print(
                summarise(pd.concat(blocks[-len(args.cost_lambda) - 1 :])).to_markdown(index=False, floatfmt=".4g"), flush=True
            )
        matrices = pd.concat(blocks)
        args.results.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(args.results / "products.csv.xz", compressed_bytes(matrices.to_csv(index=False).encode()))
    summary = summarise(matrices)
    summary.to_csv(args.results / "signal.csv", index=False)
    print(summary.to_markdown(index=False, floatfmt=".4g"))


if __name__ == "__main__":
    main()
