"""The one way this package draws a learning curve (return or cost against steps) onto matplotlib axes.

Used by the experiment report's figures (a mean over seeds with a ± std band,
:func:`sb3_grcpo.experiments.report.figures.plot_grid`) and by the zoo plugin's cost plot (one rolling mean per
run, :mod:`zoo_plugin.plot_cost`). matplotlib itself is imported by the callers.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def draw_curve(
    axes: Any,
    x: np.ndarray,
    y: np.ndarray,
    label: str,
    std: np.ndarray | None = None,
    color: str | None = None,
    lw: float = 1.4,
) -> None:
    """Draw ``y`` against ``x`` as a line, and ``y ± std`` as a shaded band when ``std`` is given.

    :param axes: matplotlib ``Axes``
    :param x: the steps (or episodes, or hours)
    :param y: the curve (a mean over seeds, or one run's rolling mean)
    :param label: the legend entry
    :param std: its spread (nan counts as 0); None: no band
    :param color: the line's colour; None: the axes' next colour
    :param lw: the line width
    """
    line_kwargs: dict[str, Any] = {"label": label, "lw": lw}
    if color is not None:
        line_kwargs["color"] = color
    (line,) = axes.plot(x, y, **line_kwargs)
    if std is not None:
        spread = np.nan_to_num(std)
        axes.fill_between(x, y - spread, y + spread, color=line.get_color(), alpha=0.2, lw=0)
