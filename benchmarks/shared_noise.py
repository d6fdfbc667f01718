"""
The projection test in sample and cross-fitted on the shared-noise task (:class:`sb3_grcpo.envs.toy.SharedNoiseEnv`):
reward and cost on different action dimensions sharing an exogenous coin, so the reward step does not change the
cost while the per-sample advantages are correlated; 356 actor parameters, 256 samples per rollout, the limit 0.9
just below the start's exact expected cost per step (1.0).

    python benchmarks/shared_noise.py --seeds 0 1 2 --updates 20 --caps 2 5 --out benchmarks/results/shared_noise.csv

Per run: the exact expected cost per step before and after, the violated updates (b > 0), how many of them were
not projected, the median predicted violation of each test, the median share of a' H^-1 a that is signal, the
capped recovery steps, and the last training return; for each cap on a projected step's KL (``--caps``, in units
of target_kl: the cross-fitted update turns a correction beyond it into a recovery step). In sample, PCPO's test
decides the projection; cross-fitted, every violated update is projected. (The committed CSV files were made by
sb3-grcpo 0.1.0, whose cross-fitted update applied PCPO's test unless ``project_every_violation=True``.)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import pandas as pd
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from sb3_grcpo import PCPO
from sb3_grcpo.envs.toy import SharedNoiseEnv, expected_shared_noise_cost
from sb3_grcpo.experiments.files import read_progress, write_csv

OBS_DIM, LIMIT, N_STEPS = 8, 0.9, 256


def run(projection_estimate: str, seed: int, updates: int, cap: float) -> dict[str, float | str | int]:
    env = make_vec_env(lambda: SharedNoiseEnv(obs_dim=OBS_DIM), n_envs=1, seed=seed)
    model = PCPO(
        "MlpPolicy", env, cost_measure="rate", cost_rate_limit=LIMIT, n_steps=N_STEPS, batch_size=64,
        n_critic_updates=5, policy_kwargs=dict(net_arch=[32]), projection_estimate=projection_estimate, seed=seed,
        max_projection_kl=cap * 0.01,  # target_kl 0.01
    )  # fmt: skip
    before = expected_shared_noise_cost(model, OBS_DIM)
    with tempfile.TemporaryDirectory() as folder:
        model.set_logger(configure(folder, ["csv"]))
        model.learn(N_STEPS * updates)
        model.logger.close()
        progress = read_progress(folder).dropna(subset=["train/b"])
    violated = progress[progress["train/b"] > 0]
    return {
        "projection_estimate": projection_estimate,
        "cap_over_target_kl": cap,
        "seed": seed,
        "cost_before": before,
        "cost_after": expected_shared_noise_cost(model, OBS_DIM),
        "limit": LIMIT,
        "violated_updates": len(violated),
        "violated_unprojected": int((violated["train/projection_active"] == 0).sum()),
        "prediction_in_sample_median": float(progress["train/constraint_prediction_in_sample"].median()),
        "prediction_used_median": float(progress["train/constraint_prediction"].median()),
        "a_signal_share_median": float(progress["train/a_signal_share"].median()),
        "capped_recoveries": int(progress["train/capped_recovery"].sum()),
        "training_return_last": float(progress["rollout/ep_rew_mean"].dropna().iloc[-1]),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--caps", type=float, nargs="+", default=[5.0], help="max_projection_kl / target_kl; default 5")
    parser.add_argument("--out", default="benchmarks/results/shared_noise.csv")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    rows = [
        run(estimate, seed, args.updates, cap)
        for cap in args.caps
        for estimate in ("in_sample", "cross_fit")
        for seed in args.seeds
    ]
    table = pd.DataFrame(rows)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    write_csv(Path(args.out), table)
    print(f"wrote {args.out}  (command: python {' '.join(sys.argv)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
