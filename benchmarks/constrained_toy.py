"""
PCPO against unconstrained TRPO on the small constrained task of the tests (:mod:`sb3_grcpo.envs.toy`):
reward = action, cost = 1 on every step with action > 0, 20-step episodes, cost limit 4. The
unconstrained optimum costs 20 per episode; the trivially safe answer earns -20.

    python benchmarks/constrained_toy.py --seeds 0 1 2 --steps 8000
"""

import argparse
from pathlib import Path

import pandas as pd
import torch as th
from sb3_contrib import TRPO
from stable_baselines3.common.env_util import make_vec_env

from sb3_grcpo import PCPO
from sb3_grcpo.envs.toy import ConstrainedBanditEnv, stochastic_episode_costs
from sb3_grcpo.experiments.files import write_csv

COST_LIMIT = 4.0
KWARGS = dict(n_steps=100, batch_size=100, gamma=0.95, target_kl=0.02, policy_kwargs=dict(net_arch=[16], log_std_init=-0.5))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=8000)
    parser.add_argument("--out", default="benchmarks/results/constrained_toy.csv")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    rows = []
    for seed in args.seeds:
        for name, cls, extra in (
            ("TRPO", TRPO, {}),
            ("PCPO-kl", PCPO, dict(cost_limit=COST_LIMIT)),
            ("PCPO-l2", PCPO, dict(cost_limit=COST_LIMIT, projection="l2")),
        ):
            model = cls("MlpPolicy", make_vec_env(ConstrainedBanditEnv, n_envs=4, seed=seed), seed=seed, **KWARGS, **extra)
            model.learn(args.steps)
            cost, reward = stochastic_episode_costs(
                model, make_vec_env(ConstrainedBanditEnv, n_envs=4, seed=100 + seed), n_steps=1000
            )
            std = th.exp(model.policy.log_std).mean().item()
            rows.append(
                dict(
                    algo=name,
                    seed=seed,
                    episode_cost=round(cost, 2),
                    episode_reward=round(reward, 2),
                    action_std=round(std, 3),
                )
            )
            print(f"{name:<8} seed {seed}  cost {cost:6.2f} (limit {COST_LIMIT})  reward {reward:7.2f}  action std {std:.3f}")
    out = Path(args.out)
    write_csv(out, pd.DataFrame(rows))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
