"""What a finished training cell records beyond its evaluations: the summary of its last training episodes
and, for a GRPCPO cell, what Phase 1 measured and where the threshold ended; for a PPOLag cell, where its
multiplier ended."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sb3_grcpo.common.costs import summarize_episodes

#: Training episodes summarised as "the training rollouts' end" in the tables.
LAST_TRAIN_EPISODES = 20


def summarize_training(rows: list[tuple[int, float, float, int]], last: int = LAST_TRAIN_EPISODES) -> dict[str, float]:
    """The last ``last`` training episodes (stochastic policy): mean reward, cost, length, violation shares and
    mean cost rate (:func:`~sb3_grcpo.common.costs.summarize_episodes`)."""
    if not rows:
        return {
            "n_episodes": 0,
            "mean_reward": math.nan,
            "mean_cost": math.nan,
            "mean_length": math.nan,
            "violation_rate": math.nan,
            "step_violation_rate": math.nan,
            "mean_cost_rate": math.nan,
        }
    tail = np.asarray(rows[-last:], dtype=float)
    stats = summarize_episodes(tail[:, 2], tail[:, 3], tail[:, 1])
    keys = ("mean_reward", "mean_cost", "mean_length", "violation_rate", "step_violation_rate", "mean_cost_rate")
    return {"n_episodes": int(len(rows)), **{key: stats[key] for key in keys}}


def grpcpo_info(model: Any) -> dict[str, Any]:
    """A trained GRPCPO's Phase-1 outcome and threshold: the measure h_psi was fitted on, mu_ref, sigma_ref, the
    reference values, delta_target and the last delta_t, and the cost limits they stand for (in that measure)."""
    constraint = model.constraint
    risk_map = getattr(constraint, "risk_map", None)
    delta_target = float(model.delta_target)
    info: dict[str, Any] = {
        # the measure h_psi was fitted on: reference_costs and the cost limits below are in its units
        "cost_measure": str(model.cost_measure),
        # how reference_costs were built from the Phase-1 episodes (whose lengths are reference_lengths)
        "reference_estimator": str(getattr(model, "reference_estimator", "episode")),
        "mu_ref": float(model.mu_ref),
        "sigma_ref": float(model.sigma_ref),
        "reference_costs": [float(c) for c in (model.reference_costs if model.reference_costs is not None else [])],
        "reference_lengths": [
            int(n) for n in (model.reference_lengths if getattr(model, "reference_lengths", None) is not None else [])
        ],
        "delta_target": delta_target,
        "delta_final": float(getattr(constraint, "delta_t", math.nan)),
    }
    if risk_map is not None:
        # The cost quantile that delta_target stands for, as GRPCPO's Phase 1 measured it (h_psi^-1, or
        # the Gaussian map of the no-risk-network ablation).
        info["reference_quantile_at_delta_target"] = float(risk_map.cost_quantile(delta_target))
        # the limits the thresholds stand for, as the constraint applies them (never below its floor, min_cost_limit)
        info["lowest_reference_cost"] = getattr(constraint, "min_cost_limit", None)
        info["cost_limit_at_delta_target"] = float(constraint.cost_limit(delta_target))
        info["cost_limit_at_delta_min"] = float(constraint.cost_limit(float(model.delta_min)))
        info["cost_limit_at_delta_max"] = float(constraint.cost_limit(float(model.delta_max)))
        info["cost_limit_final"] = (
            float(constraint.cost_limit(info["delta_final"])) if math.isfinite(info["delta_final"]) else math.nan
        )
    if info["reference_costs"]:
        info["reference_empirical_median"] = float(np.median(info["reference_costs"]))
    return info


def ppolag_info(model: Any) -> dict[str, float]:
    """A trained PPOLag's multiplier after its last update: lambda and its PID terms (``K_p P``, I, ``K_d D``)."""
    terms = {f"pid_{name}": float(value) for name, value in model.multiplier.terms().items()}
    return {"lagrange_multiplier": float(model.multiplier.multiplier), **terms}
