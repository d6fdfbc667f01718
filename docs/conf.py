"""Sphinx configuration of the sb3-grcpo documentation (``sphinx-build -W --keep-going -b html docs docs/_build``)."""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the checkout's package, also where an older copy is installed
os.environ.setdefault("MPLBACKEND", "Agg")

from sb3_grcpo.version import __version__  # noqa: E402

project = "sb3-grcpo"
author = "the sb3-grcpo developers"
copyright = "sb3-grcpo developers, MIT license"
version = release = __version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.viewcode",
    "sphinx.ext.mathjax",
    "myst_parser",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "examples"]

myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

autodoc_default_options = {"members": True, "show-inheritance": True, "member-order": "bysource"}
autodoc_typehints = "description"
autodoc_class_signature = "separated"
autosummary_generate = True
autodoc_inherit_docstrings = False  # third-party docstrings (e.g. gymnasium.Env.step) are not ours to fix

html_theme = "sphinx_rtd_theme"
html_title = f"sb3-grcpo {release}"
html_static_path: list[str] = []
