"""A picture of a fitted h_psi against the Phase-1 costs it was fitted on (GRPCPO's ``plot_risk_map``)."""

import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sb3_grcpo.common.costs import DEFAULT_COST_MEASURE
from sb3_grcpo.grpcpo.risk_network import GeneralizedRiskNetwork, rank_labels


def plot_risk_map(
    network: GeneralizedRiskNetwork,
    episode_costs: np.ndarray | Sequence[float],
    path: str | Path,
    deltas: Sequence[float] | None = (0.1, 0.5, 0.9),
    cost_measure: str = DEFAULT_COST_MEASURE,
) -> Path:
    """
    Draw the fitted h_psi against the empirical CDF of the Phase-1 costs, to a PNG.

    x: the raw reference value h_psi was fitted on (``cost_measure``: episode cost or cost rate).
    Drawn: the step ECDF ``|{j : J_j <= x}| / N``, the rank labels of eq. 12 (``|{j : J_j < J_i}| / (N - 1)``,
    the fit's targets) and the smooth h_psi; dashed verticals at the cost limits ``cost_quantile(delta)``
    for each delta in ``deltas``. Uses matplotlib's Agg canvas directly, so no global backend is switched.

    :param network: a fitted h_psi
    :param episode_costs: the reference costs J_i it was fitted on
    :param path: where to write the PNG (parent folders are created)
    :param deltas: percentiles whose cost limits are marked (None: none)
    :param cost_measure: "episode" or "rate": names the x axis
    :return: the path written
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    costs = np.sort(np.asarray(episode_costs, dtype=np.float64).reshape(-1))
    labels = rank_labels(costs)
    n_costs = costs.shape[0]
    span = max(costs[-1] - costs[0], float(network.sigma_ref), 1e-6)
    grid = np.linspace(costs[0] - 0.15 * span, costs[-1] + 0.15 * span, 600)

    figure = Figure(figsize=(7.0, 4.5), dpi=110)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot(1, 1, 1)
    ecdf_x = np.concatenate([[grid[0]], costs, [grid[-1]]])
    ecdf_y = np.concatenate([[0.0], np.arange(1, n_costs + 1) / n_costs, [1.0]])
    axes.step(ecdf_x, ecdf_y, where="post", color="0.5", label="empirical CDF of the reference costs")
    axes.scatter(costs, labels, s=16, color="tab:orange", zorder=3, label="rank labels y_i (eq. 12)")
    axes.plot(grid, network.risk_percentiles(grid), color="tab:blue", lw=2, label=r"$h_\psi$ (fitted)")
    for delta in deltas or ():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            limit = network.cost_quantile(float(delta))
        if not grid[0] <= limit <= grid[-1]:  # e.g. a bracket end: say so instead of stretching the axis
            axes.plot([], [], " ", label=f"delta={delta:g}: limit {limit:.3g}, off the plot")
            continue
        axes.axvline(limit, color="tab:red", ls="--", lw=1)
        axes.annotate(f"delta={delta:g}\nd={limit:.3g}", (limit, delta), textcoords="offset points", xytext=(4, 4), fontsize=8)
    axes.set_xlabel("episode cost J_c" if cost_measure == "episode" else "episode cost rate J_c / length (cost per step)")
    axes.set_ylabel("risk percentile")
    axes.set_ylim(-0.03, 1.03)
    statistics = f"mu_ref={float(network.mu_ref):.3g}, sigma_ref={float(network.sigma_ref):.3g}"
    axes.set_title(f"h_psi: {statistics}, m={float(network.leg_scale):.3g}, N={n_costs}")
    axes.legend(loc="lower right", fontsize=8)
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)
    return path
