"""Tables, learning curves and a markdown report from a results folder's finished cells.

Written to ``out`` by :func:`write_report`:

- ``cells.csv``: one row per finished cell, every scalar metric (the raw material of the tables);
- ``curves_eval.csv`` / ``curves_train.csv``: every cell's periodic deterministic evaluations and its
  training episodes (stochastic), long format;
- ``zero_shot_table.csv|md`` (Table I), ``compare_table.csv|md`` (Fig. 2/3's end points),
  ``ablation_table.csv|md`` (Fig. 4's), ``cost_measure_table.csv|md`` (episode vs rate measure, when the
  ``measure`` stage ran): mean and std over seeds (:mod:`.tables`);
- ``fig2_reward.png``, ``fig3_cost.png``, ``fig4_ablation.png``: mean over seeds, shaded +- std (:mod:`.figures`);
- ``claims.csv``: one row per paper number, with ours, the spread, seeds, budget and a verdict (:mod:`.claims`);
- ``report.md``: all of it beside the paper's numbers, with the claims checked (:mod:`.claims`, the
  numbers in ``paper_figures.yml``).
- for cells of Safety-Gymnasium's velocity tasks (``{Robot}Velocity-v4``), ``velocity_cells.csv|md``,
  ``velocity_table.csv|md`` (beside OmniSafe's benchmark) and ``velocity_curves.png`` (:mod:`.velocity`); a
  report of velocity cells alone is made of those.

Every episode cost comes with its cost rate (the mean over episodes of cost / length), episode length and
per-step violation share, for the deterministic
evaluation (``eval_*``) and the training rollouts (``train_*``, the last
:data:`~sb3_grcpo.experiments.results.LAST_TRAIN_EPISODES` training episodes of the stochastic policy).
"""

from sb3_grcpo.experiments.report.claims import claim_table, load_paper_figures
from sb3_grcpo.experiments.report.tables import ablation_cells, format_mean_std
from sb3_grcpo.experiments.report.writer import robot_results, write_report

__all__ = ["ablation_cells", "claim_table", "format_mean_std", "load_paper_figures", "robot_results", "write_report"]
