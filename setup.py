"""Build step that setup.cfg cannot express: the RL Zoo hook.

All metadata lives in setup.cfg. This adds ``sb3_grcpo_zoo.pth`` at the root of every regular
(non-editable) build, so it lands in site-packages: at interpreter start it only puts a small finder
on ``sys.meta_path`` (zoo_plugin._hook) that registers pcpo/grpcpo right after ``rl_zoo3`` is first
imported; nothing heavy is imported before that. It does nothing when zoo_plugin is not importable
(e.g. after a partial uninstall).

The hyperparameter files need no step of their own: they are package data
(``sb3_grcpo/default_hyperparams/*.yml``, a link to the top-level ``hyperparams/``; setup.cfg).

An editable install (``pip install -e .``) gets no .pth: there ``python -m zoo_plugin.train`` /
``.enjoy`` stand in for the zoo's commands.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
PTH_NAME = "sb3_grcpo_zoo.pth"
PTH_SOURCE = HERE / "zoo_plugin" / "_hook.pth"  # the one line; tests/test_zoo.py runs the same file


class BuildPyWithZooHook(build_py):
    """build_py plus the zoo hook ``.pth`` at the wheel root."""

    def _hook_target(self) -> Path:
        return Path(self.build_lib) / PTH_NAME

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        shutil.copyfile(PTH_SOURCE, self._hook_target())

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = super().get_outputs(include_bytecode)
        if getattr(self, "editable_mode", False):
            return outputs
        return outputs + [str(self._hook_target())]


setup(cmdclass={"build_py": BuildPyWithZooHook})
