"""The documentation: the Sphinx site builds with ``-W --keep-going``, every code example of the docs and of the
README runs (at a small budget), every relative link and image of the README and the docs' pages resolves inside the
repository, and nothing names a file outside it.

The examples are files (``docs/examples/*.py``, shown in the pages with ``literalinclude``); the README's two
examples are the same files, verbatim. Each runs in a subprocess from an empty scratch folder (the GRPCPO examples
load the PPO source that ships with the package), after :data:`PRELUDE` has cut every budget: rollouts of 64 steps
(PCPO, GRPCPO, PPOLag), at most 128 training steps, 2 Phase-1 episodes fitted to a max error of 0.25, 1 evaluation
episode, clips of 5 frames.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
EXAMPLES = sorted((DOCS / "examples").glob("*.py"))
#: The Markdown pages whose links are checked: the README and every page of the site.
PAGES = [REPO / "README.md", *sorted(DOCS.rglob("*.md"))]
IN_CI = os.environ.get("CI", "").lower() == "true"
TIMEOUT = 240

#: Runs before an example: the same calls at a budget the tests can afford.
PRELUDE = """
import runpy, sys
import torch
torch.set_num_threads(1)  # as conftest.py does: with two test processes on 2 cores, more threads only contend
import sb3_grcpo.evaluation as evaluation
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from sb3_grcpo.pcpo.pcpo import PCPO
from sb3_grcpo.grpcpo.grpcpo import GRPCPO
from sb3_grcpo.ppolag.ppolag import PPOLag

pcpo_init, grpcpo_init = PCPO.__init__, GRPCPO.__init__
learn, evaluate = OnPolicyAlgorithm.learn, evaluation.evaluate_with_cost
ppolag_init = PPOLag.__init__

def small_pcpo(self, *args, **kwargs):
    kwargs.update(n_steps=64, batch_size=64)
    pcpo_init(self, *args, **kwargs)

def small_ppolag(self, *args, **kwargs):
    kwargs.update(n_steps=64, batch_size=64)
    ppolag_init(self, *args, **kwargs)

def small_grpcpo(self, *args, **kwargs):
    kwargs.update(n_reference_episodes=2, risk_fit_max_error=0.25)
    grpcpo_init(self, *args, **kwargs)

def short_learn(self, total_timesteps, *args, **kwargs):
    return learn(self, min(int(total_timesteps), 128), *args, **kwargs)

def one_episode(model, env, n_eval_episodes=50, deterministic=True):
    return evaluate(model, env, n_eval_episodes=1, deterministic=deterministic)

PCPO.__init__, GRPCPO.__init__, OnPolicyAlgorithm.learn = small_pcpo, small_grpcpo, short_learn
PPOLag.__init__ = small_ppolag
evaluation.evaluate_with_cost = one_episode
if "videos" in sys.modules or sys.argv[1].endswith("videos.py"):
    import sb3_grcpo.videos as videos
    frames = videos.policy_frames

    def short_frames(env, model, stats, n_steps=100, **kwargs):
        return frames(env, model, stats, n_steps=min(n_steps, 5), **kwargs)

    videos.policy_frames = short_frames
runpy.run_path(sys.argv[1], run_name="__main__")
"""

#: Examples that render: they run where MuJoCo gets an OpenGL context (always in CI).
RENDERING = {"videos.py"}


def python_blocks(path: Path) -> list[str]:
    """The fenced ``python`` code blocks of a Markdown file."""
    return [m.group(1) for m in re.finditer(r"^```python\n(.*?)^```", path.read_text(), flags=re.S | re.M)]


def _rendering_available() -> bool:
    try:
        from sb3_grcpo.videos import body_frame

        body_frame("HopperTilt-v4", width=16, height=16)
    except Exception:  # noqa: BLE001 - any failure to render means no usable GL here
        return False
    return True


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.name)
def test_example_runs_at_a_small_budget(example, tmp_path):
    if example.name in RENDERING and not _rendering_available():
        if IN_CI:
            pytest.fail(f"CI must run {example.name}: no headless OpenGL for MuJoCo (MUJOCO_GL={os.environ.get('MUJOCO_GL')})")
        pytest.skip("no headless OpenGL for MuJoCo")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]), "MPLBACKEND": "Agg"}
    env.setdefault("MUJOCO_GL", "egl")
    env["OMP_NUM_THREADS"] = "1"
    result = subprocess.run(
        [sys.executable, "-c", PRELUDE, str(example)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
    )
    assert result.returncode == 0, result.stderr[-4000:]


def test_the_readme_examples_are_the_example_files():
    blocks = python_blocks(REPO / "README.md")
    files = {path.read_text().strip("\n") for path in EXAMPLES}
    assert len(blocks) == 2
    for block in blocks:
        assert block.strip("\n") in files, f"a README example differs from every docs/examples file:\n{block}"
    for block in (b for page in DOCS.rglob("*.md") for b in python_blocks(page)):
        pytest.fail(f"a docs page has an inline python block (put it in docs/examples/ and literalinclude it):\n{block}")


def test_every_example_is_shown_in_the_docs():
    shown = "\n".join(page.read_text() for page in DOCS.rglob("*.md"))
    for example in EXAMPLES:
        assert f"../examples/{example.name}" in shown, f"{example.name} is in no page"


#: Markdown links and images ``[text](target)``, and MyST's file roles and directives (``{download}`text <target>```,
#: ``{literalinclude} target``, ``{include} target``).
LINK_PATTERNS = [
    re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)"),
    re.compile(r"\{download\}`[^`<]*<([^>]+)>`"),
    re.compile(r"^```\{(?:literalinclude|include)\}\s+(\S+)", re.M),
]


def relative_links(page: Path) -> list[str]:
    text = re.sub(r"^```(?!\{).*?^```", "", page.read_text(), flags=re.S | re.M)  # no links inside code blocks
    targets = [m.group(1) for pattern in LINK_PATTERNS for m in pattern.finditer(text)]
    return [t for t in targets if not re.match(r"[a-z]+:", t) and not t.startswith("#")]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves_inside_the_repository(page):
    links = relative_links(page)
    for link in links:
        target = (page.parent / link.split("#")[0]).resolve()
        assert target.is_relative_to(REPO), f"{page.name}: {link} points outside the repository"
        assert target.exists(), f"{page.name}: {link} does not exist"
    if page.name == "README.md":
        assert len(links) > 10


def test_the_readme_is_a_front_page():
    assert len((REPO / "README.md").read_text().splitlines()) <= 200


def test_nothing_names_a_file_outside_the_repository():
    pattern = re.compile(r"\.\./shared|SPEC|issue [0-9]")
    roots = [REPO / "sb3_grcpo", REPO / "zoo_plugin", DOCS, REPO / "README.md"]
    files = [p for root in roots for p in ([root] if root.is_file() else root.rglob("*")) if p.is_file()]
    hits = []
    for path in files:
        if "_build" in path.parts or path.suffix in {".gif", ".png", ".pyc"}:
            continue
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if pattern.search(line):
                hits.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_the_report_aggregates_are_ignored():
    """What ``sb3-grcpo report`` rebuilds from cells is not added to the results again (.gitignore), in every study,
    and a cell's CSV files are committed gzip-compressed only."""
    paths = [
        "benchmarks/results/evaluation/cells.csv",
        "benchmarks/results/evaluation/combined/curves_train.csv",
        "benchmarks/results/cost_measure/curves_eval.csv",
        "benchmarks/results/robustness/cross_fit/report/curves_train.csv",
        "benchmarks/results/robustness/cross_fit/report/cells.csv",
        "benchmarks/results/evaluation/cells_paper_budget/train/AntLongLeg-v4/grpcpo/seed0/vecnormalize.pkl",
        "benchmarks/results/evaluation/cells_paper_budget/source/AntTilt-v4/ppo/seed0/model.zip",
        "benchmarks/results/evaluation/fig3_cost.png",  # the report's figures but the one a page shows
        "benchmarks/results/evaluation/combined/fig2_reward.png",
        "benchmarks/results/robustness/cross_fit/report/robustness_curves.png",
        "benchmarks/results/evaluation/cells/train/HopperLongLeg-v4/grpcpo/seed0/eval.csv",  # plain cell CSV files
        "benchmarks/results/cost_measure/cells/train/HopperLongLeg-v4/grpcpo/seed0/progress.csv",
    ]
    kept = [
        "benchmarks/results/evaluation/cells/source/HopperTilt-v4/ppo/seed0/model.zip",
        "benchmarks/results/evaluation/fig2_reward.png",
        "benchmarks/results/evaluation/cells/train/HopperLongLeg-v4/grpcpo/seed0/eval.csv.xz",
        "benchmarks/results/robustness/steps250k/curves.png",  # made by a script the tree no longer has
    ]
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    for path in paths:
        assert subprocess.run(["git", "check-ignore", "--no-index", "-q", path], cwd=REPO).returncode == 0, path
    for path in kept:
        assert subprocess.run(["git", "check-ignore", "--no-index", "-q", path], cwd=REPO).returncode == 1, path


def test_the_site_builds_without_a_warning(tmp_path):
    missing = [name for name in ("sphinx", "sphinx_rtd_theme", "myst_parser") if importlib.util.find_spec(name) is None]
    if missing:
        reason = f'the docs extra is not installed ({", ".join(missing)} missing): pip install ".[docs]"'
        if IN_CI:
            pytest.fail(f"CI must build the docs: {reason}")
        pytest.skip(reason)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]), "MPLBACKEND": "Agg"}
    command = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(DOCS), str(tmp_path / "html")]
    command += ["-d", str(tmp_path / "doctrees")]
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=TIMEOUT)
    assert result.returncode == 0, (result.stdout + result.stderr)[-6000:]
    assert (tmp_path / "html" / "api" / "algorithms.html").is_file()
