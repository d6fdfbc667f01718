"""Build step that setup.cfg cannot express: the RL Zoo hook and the zoo hyperparameter files.

All metadata lives in setup.cfg. This adds to every regular (non-editable) build:

- ``sb3_grcpo_zoo.pth`` at the wheel root, so it lands in site-packages: at interpreter start it
  only puts a small finder on ``sys.meta_path`` (zoo_plugin._hook) that registers pcpo/grpcpo right
  after ``rl_zoo3`` is first imported; nothing heavy is imported before that. It does nothing when
  zoo_plugin is not importable (e.g. after a partial uninstall).
- ``hyperparams/*.yml`` copied to ``zoo_plugin/hyperparams/``, the defaults register() points the zoo at.

An editable install (``pip install -e .``) gets neither .pth nor copies: there
``python -m zoo_plugin.train`` / ``.enjoy`` stand in for the zoo's commands (and read the
repository's hyperparams/).
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
PTH_NAME = "sb3_grcpo_zoo.pth"
PTH_SOURCE = HERE / "zoo_plugin" / "_hook.pth"  # the one line; tests/test_zoo.py runs the same file


class BuildPyWithZooHook(build_py):
    """build_py plus the zoo hook ``.pth`` (wheel root) and ``zoo_plugin/hyperparams/*.yml``."""

    def _zoo_files(self) -> dict[Path, Path]:
        build_lib = Path(self.build_lib)
        files: dict[Path, Path] = {build_lib / PTH_NAME: PTH_SOURCE}
        ymls = sorted((HERE / "hyperparams").glob("*.yml"))
        if not ymls:
            raise FileNotFoundError(f"{HERE / 'hyperparams'} holds no *.yml: the zoo plugin would ship without defaults.")
        for yml in ymls:
            files[build_lib / "zoo_plugin" / "hyperparams" / yml.name] = yml
        return files

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        for target, source in self._zoo_files().items():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source, target)

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = super().get_outputs(include_bytecode)
        if getattr(self, "editable_mode", False):
            return outputs
        return outputs + [str(path) for path in self._zoo_files()]


setup(cmdclass={"build_py": BuildPyWithZooHook})
