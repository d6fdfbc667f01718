"""The arms of the evaluation: what each trains, with which settings, from where, under which limit.

An arm is one frozen :class:`Arm` in :data:`ARMS`; a study (:class:`Study`, in :data:`STUDIES`) is a list of
arms that one ``sb3-grcpo`` command runs and one report table shows. Building a model is the same for every
arm (:func:`sb3_grcpo.experiments.models.build_model`), so adding an arm is one entry here.

Each arm names its cost measure, so a cell means the same thing whatever the package default is: the arms
without ``_rate`` in their name keep the paper's episode measure.

A study trains on one kind of task (:attr:`Study.task`, :data:`~sb3_grcpo.experiments.config.TASKS`): the transfer's
target bodies, or Safety-Gymnasium's velocity tasks, whose arms all start from scratch (there is no source there).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from sb3_grcpo.experiments.config import TASK_TARGETS, TASKS

#: Where an arm's policy starts: a fresh network, the PPO source's weights, or a fresh network with the
#: source as the reference policy pi_ref of Phase 1 (GRPCPO's "w/o reference normalisation" ablation).
STARTS: tuple[str, ...] = ("scratch", "source", "reference_only")
#: The algorithms an arm can train (the classes of :func:`sb3_grcpo.hyperparams.algo_class`).
ARM_ALGOS: tuple[str, ...] = ("ppo", "trpo", "pcpo", "grpcpo", "ppolag")
#: The hyperparameter files an arm's settings come from (``hyperparams/{settings}.yml``).
SETTINGS_FILES: tuple[str, ...] = ("ppo", "pcpo", "grpcpo", "ppolag")
#: The algorithms whose arms hold a constraint of their own settings (an absolute limit, in the arm's cost measure)
#: or, for GRPCPO, a relative one.
CONSTRAINED_ARM_ALGOS: tuple[str, ...] = ("pcpo", "grpcpo", "ppolag")


def _frozen(mapping: Mapping[str, Any]) -> Mapping[str, Any]:
    return MappingProxyType(dict(mapping))


@dataclass(frozen=True)
class Arm:
    """One arm of the evaluation.

    :param name: the arm's name, also the method folder of its cells (``train/{env}/{name}/seed{s}``)
    :param algo: the algorithm it trains: "ppo", "trpo" (sb3-contrib's, the unconstrained peer of PCPO),
        "pcpo", "grpcpo" or "ppolag" (PPO with a PID-Lagrangian multiplier)
    :param settings: the hyperparameter file its settings come from ("ppo", "pcpo", "grpcpo" or "ppolag"); keys the
        algorithm does not take are left out (PCPO from the source reads GRPCPO's file, TRPO reads PCPO's)
    :param switches: constructor arguments on top of the settings (the arm's own: its cost measure, an ablation)
    :param start: "scratch", "source" (the PPO source's weights) or "reference_only" (see :data:`STARTS`)
    :param limit_from: the GRPCPO arm whose Phase-1 reference quantile at delta_target (same env and seed) is
        this arm's absolute limit; None: the limit of the settings (or none, for PPO and TRPO)
    :param description: what the arm is, in one line (the report's tables and the CLI's help)
    :param retired_in: None for an arm that runs; else the package version that retired it: its committed cells were
        made by an earlier version with settings this one no longer has, so it is reported, not run
    """

    name: str
    algo: str
    settings: str
    switches: Mapping[str, Any] = field(default_factory=dict)
    start: str = "scratch"
    limit_from: str | None = None
    description: str = ""
    retired_in: str | None = None

    def __post_init__(self) -> None:
        if self.algo not in ARM_ALGOS:
            raise ValueError(f"Arm {self.name!r}: unknown algo {self.algo!r}, use one of {list(ARM_ALGOS)}.")
        if self.settings not in SETTINGS_FILES:
            raise ValueError(f"Arm {self.name!r}: unknown settings {self.settings!r}, use one of {list(SETTINGS_FILES)}.")
        if self.start not in STARTS:
            raise ValueError(f"Arm {self.name!r}: unknown start {self.start!r}, use one of {list(STARTS)}.")
        if self.start == "reference_only" and self.algo != "grpcpo":
            raise ValueError(f"Arm {self.name!r}: only GRPCPO has a reference policy apart from its start.")
        object.__setattr__(self, "switches", _frozen(self.switches))

    @property
    def model_class(self) -> type:
        """The class the arm trains: its algorithm's."""
        from sb3_grcpo.hyperparams import algo_class

        return algo_class(self.algo)

    @property
    def from_source(self) -> bool:
        """Whether the arm needs the PPO source (as its start or as GRPCPO's reference policy)."""
        return self.start != "scratch"


EPISODE: Mapping[str, Any] = _frozen({"cost_measure": "episode"})
RATE: Mapping[str, Any] = _frozen({"cost_measure": "rate"})

#: Every arm, by name.
ARMS: Mapping[str, Arm] = MappingProxyType(
    {
        arm.name: arm
        for arm in (
            Arm("ppo", "ppo", "ppo", description="PPO from scratch (ppo.yml; also the settings of the sources)"),
            Arm(
                "trpo",
                "trpo",
                "pcpo",
                description="sb3-contrib's TRPO from scratch with PCPO's settings (pcpo.yml): the unconstrained peer",
            ),
            Arm("pcpo", "pcpo", "pcpo", EPISODE, description="PCPO from scratch, the paper's episode measure"),
            Arm(
                "pcpo_rate",
                "pcpo",
                "pcpo",
                RATE,
                description="PCPO from scratch, rate measure (cost_rate_limit = pcpo.yml's cost_limit / the env's horizon)",
            ),
            Arm(
                "pcpo_rate_in_sample",
                "pcpo",
                "pcpo",
                {**RATE, "projection_estimate": "in_sample"},
                description=(
                    "PCPO from scratch, rate measure, the projection decided in sample (projection_estimate='in_sample': "
                    "the papers' form and this package's earlier update)"
                ),
            ),
            Arm(
                "pcpo_rate_pooled_cost",
                "pcpo",
                "pcpo",
                {**RATE, "cost_gradient_rollouts": 4, "cost_gradient_decay": 0.5},
                description=(
                    "PCPO from scratch, rate measure, the cost gradient pooled over the last 4 rollouts with importance "
                    "weights 0.5 ** age (the cross-fitted update of an absolute limit since 0.3.0: pcpo_rate)"
                ),
                retired_in="0.3.0",
            ),
            Arm(
                "pcpo_rate_cross_fit_test",
                "pcpo",
                "pcpo",
                {**RATE, "projection_estimate": "cross_fit_test"},
                description=(
                    "PCPO from scratch, rate measure, the projection decided cross-fitted and its correction sized in "
                    "sample (projection_estimate='cross_fit_test')"
                ),
                retired_in="0.2.0",
            ),
            Arm(
                "pcpo_rate_confident",
                "pcpo",
                "pcpo",
                {**RATE, "cost_confidence_sigmas": 1.0},
                description=(
                    "PCPO from scratch, rate measure, the limit held by the measured rate plus one standard error "
                    "(cost_confidence_sigmas=1: an upper confidence bound)"
                ),
                retired_in="0.2.0",
            ),
            Arm(
                "pcpo_rate_every_violation",
                "pcpo",
                "pcpo",
                {**RATE, "project_every_violation": True},
                description=(
                    "PCPO from scratch, rate measure, every violated update projected, a predicted help of the reward "
                    "step not counted (project_every_violation=True)"
                ),
                retired_in="0.2.0",
            ),
            Arm(
                "ppolag_rate",
                "ppolag",
                "ppolag",
                RATE,
                description=(
                    "PPOLag from scratch (ppolag.yml: PPO with OmniSafe's CPPOPID multiplier), rate measure "
                    "(cost_rate_limit = ppolag.yml's cost_limit / the env's horizon)"
                ),
            ),
            Arm(
                "grpcpo",
                "grpcpo",
                "grpcpo",
                EPISODE,
                "source",
                description="GRPCPO, full method (quantile linearisation) from the source, the paper's episode measure",
            ),
            Arm(
                "grpcpo_rate",
                "grpcpo",
                "grpcpo",
                RATE,
                "source",
                description=(
                    "GRPCPO from the source, rate measure (cost_measure='rate': h_psi fitted on the reference cost rates)"
                ),
            ),
            Arm(
                "grpcpo_no_risk_net",
                "grpcpo",
                "grpcpo",
                {**EPISODE, "use_risk_network": False},
                "source",
                description="w/o generalized risk network (use_risk_network=False)",
            ),
            Arm(
                "grpcpo_fixed_threshold",
                "grpcpo",
                "grpcpo",
                {**EPISODE, "adaptive_threshold": False},
                "source",
                description="w/o adaptive threshold (delta fixed at delta_target)",
            ),
            Arm(
                "grpcpo_random_init",
                "grpcpo",
                "grpcpo",
                EPISODE,
                "reference_only",
                description="w/o reference normalisation: random init, pi_ref still the source",
            ),
            Arm(
                "grpcpo_chain",
                "grpcpo",
                "grpcpo",
                {**EPISODE, "risk_linearization": "chain"},
                "source",
                description="GRPCPO with risk_linearization='chain' (literal eq. 14 linearisation)",
            ),
            Arm(
                "pcpo_source_quantile",
                "pcpo",
                "grpcpo",
                EPISODE,
                "source",
                limit_from="grpcpo",
                description="PCPO from the source, cost_limit = the reference cost quantile at delta_target",
            ),
            Arm(
                "pcpo_source_quantile_rate",
                "pcpo",
                "grpcpo",
                RATE,
                "source",
                limit_from="grpcpo_rate",
                description=(
                    "PCPO from the source, rate measure, cost_rate_limit = the reference cost-rate quantile at delta_target"
                ),
            ),
        )
    }
)


@dataclass(frozen=True)
class Study:
    """A list of arms that one command runs (``sb3-grcpo {command}``) and one report table shows.

    :param name: the command and the stage name
    :param arms: every arm of the study, in the order of its table
    :param own_arms: the arms that mark a (env, seed) as this study's in a results folder (studies share cells;
        empty: all of :attr:`arms`)
    :param default_arms: what the command runs when no arm is named (empty: all of :attr:`arms`)
    :param descriptions: the study's line for an arm where it says more than :attr:`Arm.description`
    :param default_variants: the targets it runs by default (target bodies, or the velocity task)
    :param task: what it trains on (:data:`~sb3_grcpo.experiments.config.TASKS`): "transfer" (the leg variants, with
        the PPO sources on the stock body) or "velocity" (Safety-Gymnasium's velocity tasks, every arm from scratch)
    """

    name: str
    arms: tuple[str, ...]
    own_arms: tuple[str, ...] = ()
    default_arms: tuple[str, ...] = ()
    descriptions: Mapping[str, str] = field(default_factory=dict)
    default_variants: tuple[str, ...] = ("ShortLeg", "LongLeg")
    task: str = "transfer"

    def __post_init__(self) -> None:
        unknown = [a for a in (*self.arms, *self.default_arms, *self.own_arms, *self.descriptions) if a not in ARMS]
        if unknown:
            raise ValueError(f"Study {self.name!r} names unknown arms {unknown}: add them to ARMS.")
        if not set(self.default_arms) <= set(self.arms) or not set(self.own_arms) <= set(self.arms):
            raise ValueError(f"Study {self.name!r}: default_arms and own_arms must be among its arms.")
        if self.task not in TASKS or not set(self.default_variants) <= set(TASK_TARGETS[self.task]):
            raise ValueError(
                f"Study {self.name!r}: task {self.task!r} with targets {list(self.default_variants)}; use a task of "
                f"{list(TASKS)} with its targets ({dict(TASK_TARGETS)})."
            )
        from_source = [a for a in self.arms if ARMS[a].from_source]
        if self.task != "transfer" and from_source:
            raise ValueError(f"Study {self.name!r}: a {self.task} task has no source, so {from_source} cannot run on it.")
        object.__setattr__(self, "descriptions", _frozen(self.descriptions))
        object.__setattr__(self, "default_arms", self.default_arms or self.arms)
        object.__setattr__(self, "own_arms", self.own_arms or self.arms)

    @property
    def runnable_arms(self) -> tuple[str, ...]:
        """The arms a command can run: all but the retired ones (:attr:`Arm.retired_in`)."""
        return tuple(arm for arm in self.arms if ARMS[arm].retired_in is None)

    def describe(self) -> dict[str, str]:
        """arm -> its line in this study (in the table's order)."""
        return {arm: self.descriptions.get(arm, ARMS[arm].description) for arm in self.arms}


#: The studies, by command.
STUDIES: Mapping[str, Study] = MappingProxyType(
    {
        study.name: study
        for study in (
            # The comparison (paper section V.C): PPO and PCPO from scratch, GRPCPO from the source, in the
            # paper's episode form and with the rate measure (the package default).
            Study(
                "compare",
                arms=("ppo", "pcpo", "pcpo_rate", "grpcpo", "grpcpo_rate"),
                default_arms=("ppo", "pcpo_rate", "grpcpo_rate"),
            ),
            # The ablations (paper section V.D, plus the comparison the paper lacks).
            Study(
                "ablate",
                arms=(
                    "grpcpo",
                    "grpcpo_no_risk_net",
                    "grpcpo_fixed_threshold",
                    "grpcpo_random_init",
                    "grpcpo_chain",
                    "pcpo_source_quantile",
                ),
                own_arms=(
                    "grpcpo_no_risk_net",
                    "grpcpo_fixed_threshold",
                    "grpcpo_random_init",
                    "grpcpo_chain",
                    "pcpo_source_quantile",
                ),
                default_variants=("LongLeg",),
            ),
            # The cost measures: GRPCPO and PCPO from the source at the reference quantile with each measure, and
            # PCPO from scratch with the rate measure. The episode-measure arms are the ablation's cells.
            Study(
                "measure",
                arms=("grpcpo", "grpcpo_rate", "pcpo_source_quantile", "pcpo_source_quantile_rate", "pcpo_rate"),
                own_arms=("grpcpo_rate", "pcpo_source_quantile_rate", "pcpo_rate"),
                descriptions={
                    "grpcpo": "GRPCPO from the source, episode measure (the reference distribution of episode costs)",
                },
            ),
            # PCPO's robustness across seeds on a task it can meet by falling: PCPO from scratch with each
            # measure, and with the projection decided in sample, beside the unconstrained TRPO with the same
            # settings.
            Study(
                "robust",
                arms=(
                    "trpo",
                    "pcpo",
                    "pcpo_rate_in_sample",
                    "pcpo_rate",
                    "pcpo_rate_cross_fit_test",
                    "pcpo_rate_confident",
                    "pcpo_rate_every_violation",
                    "pcpo_rate_pooled_cost",
                ),
                default_arms=("trpo", "pcpo_rate_in_sample", "pcpo_rate"),
                own_arms=("trpo",),
                default_variants=("LongLeg",),
            ),
            # Safety-Gymnasium's velocity tasks: PCPO and PPOLag from scratch, each with its package settings.
            Study(
                "velocity",
                arms=("pcpo_rate", "ppolag_rate"),
                default_variants=("Velocity",),
                task="velocity",
            ),
        )
    }
)

#: The arms whose limit is another arm's reference quantile -> that arm (it must finish first).
DEPENDENT_ARMS: Mapping[str, str] = MappingProxyType(
    {arm.name: arm.limit_from for arm in ARMS.values() if arm.limit_from is not None}
)
#: The paper's comparison: PCPO and GRPCPO in the paper's episode form (the committed Hopper/Walker2d evaluation).
PAPER_COMPARE_METHODS: tuple[str, ...] = ("ppo", "pcpo", "grpcpo")
#: The studies' arms and their lines, as the report and the CLI name them.
COMPARE_METHODS: tuple[str, ...] = STUDIES["compare"].arms
DEFAULT_COMPARE_METHODS: tuple[str, ...] = STUDIES["compare"].default_arms
ABLATION_ARMS: dict[str, str] = STUDIES["ablate"].describe()
COST_MEASURE_ARMS: dict[str, str] = STUDIES["measure"].describe()
ROBUSTNESS_ARMS: dict[str, str] = STUDIES["robust"].describe()


def arm(name: str) -> Arm:
    """The arm called ``name``.

    :raises ValueError: naming the arms there are
    """
    if name not in ARMS:
        raise ValueError(f"Unknown arm {name!r}: use one of {list(ARMS)}.")
    return ARMS[name]
