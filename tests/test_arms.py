"""The arm registry (sb3_grcpo.experiments.arms): every registered arm builds from its entry alone and runs one
update; each study's arms are registered arms; a bad entry is refused where it is written."""

from __future__ import annotations

import math

import pytest

from sb3_grcpo.experiments.arms import ARMS, DEPENDENT_ARMS, STUDIES, Arm, Study
from sb3_grcpo.experiments.cells import Experiment, cell_dir, source_cell, train_cell
from sb3_grcpo.experiments.config import parse_overrides
from sb3_grcpo.experiments.files import write_json
from sb3_grcpo.experiments.models import build_model

ENV = "HopperLongLeg-v4"
N_STEPS = 64


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    """A results folder with a (barely trained) PPO source of Hopper, and the Phase-1 outcome of the GRPCPO
    cells that the dependent arms take their limits from."""
    root = tmp_path_factory.mktemp("arms")
    overrides = parse_overrides([f"n_steps={N_STEPS}", "batch_size=32", "grpcpo:n_reference_episodes=2"])
    experiment = Experiment(str(root), overrides=overrides)
    source = source_cell("Hopper", 0)
    model, _ = build_model(experiment, source.env, source.method, 0)
    model.learn(N_STEPS)
    folder = cell_dir(experiment, source)
    model.save(folder / "model.zip")
    model.get_vec_normalize_env().save(str(folder / "vecnormalize.pkl"))
    write_json(folder / "result.json", {"cell": source.id})
    for dependent, reference in DEPENDENT_ARMS.items():
        measure = ARMS[dependent].switches["cost_measure"]
        quantile = 0.05 if measure == "rate" else 30.0
        write_json(
            cell_dir(experiment, train_cell(ENV, reference, 0)) / "result.json",
            {"cost_measure": measure, "grpcpo": {"reference_quantile_at_delta_target": quantile}},
        )
    return experiment


@pytest.mark.parametrize("name", [name for name, spec in ARMS.items() if spec.retired_in is None])
def test_every_registered_arm_builds_from_its_entry_and_runs_one_update(experiment, name):
    spec = ARMS[name]
    model, info = build_model(experiment, ENV, name, 0)
    assert info["algo"] == spec.algo and type(model) is spec.model_class  # the algorithm's class, or its candidate's
    for key, value in spec.switches.items():  # the arm's own switches reached the constructor
        assert info["hyperparams"][key] == value
        assert getattr(model, key, value) == value
    assert ("source" in info) == spec.from_source
    if spec.limit_from is not None:  # the limit is the GRPCPO cell's reference quantile, in its measure's units
        limit_key = "cost_rate_limit" if spec.switches["cost_measure"] == "rate" else "cost_limit"
        assert info["cost_limit_from"] == train_cell(ENV, spec.limit_from, 0).id
        assert getattr(model, limit_key) == pytest.approx(info[limit_key])
    model.learn(N_STEPS)
    assert model.num_timesteps >= N_STEPS
    if spec.algo == "pcpo":
        assert model._n_updates == 1 and math.isfinite(model.constrained_limit)
    if spec.algo == "grpcpo":  # Phase 1 ran on the source, then one constrained update
        assert model._n_updates == 1 and model.phase1_done and len(model.reference_lengths) == 2
    model.get_env().close()


def test_each_study_names_registered_arms_and_each_dependent_arm_follows_a_grpcpo_arm():
    for study in STUDIES.values():
        assert set(study.arms) <= set(ARMS) and set(study.default_arms) <= set(study.arms)
        assert list(study.describe()) == list(study.arms) and all(study.describe().values())
    for dependent, reference in DEPENDENT_ARMS.items():
        assert ARMS[reference].algo == "grpcpo"
        assert ARMS[reference].switches["cost_measure"] == ARMS[dependent].switches["cost_measure"]


def test_an_arm_is_frozen_and_a_bad_entry_is_refused_where_it_is_written():
    with pytest.raises(AttributeError):
        ARMS["pcpo"].algo = "ppo"  # type: ignore[misc]
    with pytest.raises(TypeError):
        ARMS["pcpo"].switches["cost_measure"] = "rate"  # type: ignore[index]
    with pytest.raises(ValueError, match="unknown algo 'sac'"):
        Arm("x", "sac", "pcpo")
    with pytest.raises(ValueError, match="unknown start 'halfway'"):
        Arm("x", "pcpo", "pcpo", start="halfway")
    with pytest.raises(ValueError, match="only GRPCPO has a reference policy"):
        Arm("x", "pcpo", "pcpo", start="reference_only")
    with pytest.raises(ValueError, match="unknown arms \\['nope'\\]"):
        Study("s", arms=("pcpo", "nope"), own_arms=("pcpo",))
    assert Study("s", arms=("pcpo", "ppo"), own_arms=("pcpo",)).default_arms == ("pcpo", "ppo")  # all by default


def test_a_users_hyperparameter_folder_replaces_the_packages_file_of_each_algorithm_it_holds(tmp_path):
    import yaml

    from sb3_grcpo.experiments.config import method_settings
    from sb3_grcpo.hyperparams import hyperparams_file, read_entries

    ours = read_entries(hyperparams_file("pcpo"))
    entry = {**ours[ENV], "cost_limit": 7.0, "n_steps": 128}
    (tmp_path / "pcpo.yml").write_text(yaml.safe_dump({ENV: entry}))
    assert method_settings("pcpo", ENV, hyperparams_dir=tmp_path).kwargs["cost_limit"] == 7.0
    package = method_settings("ppo", ENV, hyperparams_dir=tmp_path)  # no ppo.yml there: the package's
    assert package.kwargs == method_settings("ppo", ENV).kwargs
    experiment = Experiment(str(tmp_path / "runs"), hyperparams_dir=str(tmp_path))
    model, info = build_model(experiment, ENV, "pcpo", 0)
    assert model.cost_limit == 7.0 and info["cost_limit"] == 7.0 and info["hyperparams"]["n_steps"] == 128
    model.get_env().close()
    with pytest.raises(FileNotFoundError, match="is not a folder"):
        method_settings("pcpo", ENV, hyperparams_dir=tmp_path / "missing")


def test_a_retired_arm_is_reported_not_run(experiment):
    """A retired arm stays in its study (the report shows its committed cells) but is not among the arms a command
    runs, and building its model says why."""
    from sb3_grcpo.experiments.arms import STUDIES

    retired = [name for name, spec in ARMS.items() if spec.retired_in is not None]
    assert retired
    for name in retired:
        studies = [study for study in STUDIES.values() if name in study.arms]
        assert studies and all(name not in study.runnable_arms for study in studies)
        with pytest.raises(ValueError, match=f"{name}' was retired in sb3-grcpo"):
            build_model(experiment, ENV, name, 0)
