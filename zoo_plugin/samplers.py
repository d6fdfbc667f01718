"""Optuna samplers and converters for ``-optimize`` with ``--algo pcpo`` / ``--algo grpcpo``.

They follow rl_zoo3's signature ``sample(trial, n_actions, n_envs, additional_args) -> kwargs`` and
tune only what the constrained methods add; everything else comes from the algo's yml entry
(the paper's settings). The parameters are stored under their constructor names, so the
converters (``--trial-id`` / loading the best trial) are the identity.

How trials are scored (return and safety) is :class:`zoo_plugin.tuning.CostTrialEvalCallback`'s
job, not the sampler's.
"""

from __future__ import annotations

from typing import Any

import optuna

# GRPCPO: eq. 15, delta_{t+1} = clip(delta_t - alpha (p_hat_t - delta_target), delta_min, delta_max).
# - delta_target in [0.2, 0.8]: it is a percentile of the reference episode-cost distribution and must
#   lie in [delta_min, delta_max] = [0.1, 0.9] (the paper's bounds, checked by GRPCPO); keeping 0.1 of
#   margin leaves the integral controller room to move both ways, and with the default 30 reference
#   episodes a percentile resolves steps of 1/29 ~ 0.035, so values nearer 0 or 1 rest on 1-3 episodes.
# - alpha in [1e-3, 0.1], log scale (it is a gain): per update delta moves by at most alpha, so sweeping
#   the clip range (0.8) takes >= 0.8 / alpha updates; a 1M-step run with n_steps 2048 has ~490 updates.
#   alpha = 1e-3 needs ~800 updates (in effect a fixed threshold, the paper's ablation), alpha = 0.1 only
#   8 (close to bang-bang). The paper's 0.02 (40 updates) sits in the middle on the log scale.
GRPCPO_DELTA_TARGET_RANGE = (0.2, 0.8)
GRPCPO_ALPHA_RANGE = (1e-3, 0.1)

# PCPO:
# - cost_limit in [5, 100] tilted steps per episode, log scale: 25 is the default; a random-init policy
#   already sees ~17 tilted steps per episode on Walker2d, so limits below ~5 are infeasible
#   from the start, and above ~100 (10% of a 1000-step episode) the constraint is rarely active.
# - target_kl in [1e-3, 0.05], log scale: the trust region delta of PCPO's reward step. The TRPO sampler's
#   upper end is 0.1; PCPO's projection adds up to b^2 / (2 a.p) of KL on top of it, so the
#   range stops at 0.05.
PCPO_COST_LIMIT_RANGE = (5.0, 100.0)
PCPO_TARGET_KL_RANGE = (1e-3, 0.05)


def sample_grpcpo_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Sample GRPCPO's adaptive-threshold parameters: ``delta_target`` and ``alpha`` (eq. 15)."""
    return {
        "delta_target": trial.suggest_float("delta_target", *GRPCPO_DELTA_TARGET_RANGE),
        "alpha": trial.suggest_float("alpha", *GRPCPO_ALPHA_RANGE, log=True),
    }


def sample_pcpo_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Sample PCPO's ``cost_limit`` (d, per episode) and ``target_kl`` (the trust region delta)."""
    return {
        "cost_limit": trial.suggest_float("cost_limit", *PCPO_COST_LIMIT_RANGE, log=True),
        "target_kl": trial.suggest_float("target_kl", *PCPO_TARGET_KL_RANGE, log=True),
    }


def convert_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """Trial params -> constructor kwargs (the samplers use the constructor names)."""
    return dict(sampled_params)
