"""Sphinx configuration of the pkmcross documentation.

Build: ``python -m sphinx -W -b html docs docs/_build/html`` (nothing is fetched: MathJax is
served from the build's own ``_static/mathjax``).
"""

import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "_ext"))
sys.path.insert(0, os.path.join(HERE, "..", "src"))       # the checkout's package, not an old install

import pkmcross  # noqa: E402

project = "pkmcross"
author = "the pkmcross developers"
copyright = "2026, " + author
release = version = pkmcross.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",          # reads the numpydoc sections of the docstrings
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",       # MathJax 3 copied into _static: no CDN at build or view
    "pkmcross_docs",                # API pages, undocumented-name check, CLI and schema tables
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "README.md"]

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
myst_dmath_double_inline = True

autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_default_options = {"show-inheritance": True}
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_param = False       # types like "(n_dof,) array, rad" stay text, not cross-references

html_theme = "furo"
html_title = f"pkmcross {release}"
html_static_path = []
html_theme_options = {"navigation_with_keys": True}
pygments_style = "sphinx"
# docstring types such as "(n_dof,) array, rad" name sizes, not objects: their words match
# several attributes called n_dof; an ambiguous match is no error in a type
suppress_warnings = ["ref.python"]
smartquotes_action = "qe"        # quotes and ellipses only: "--flag" must stay two hyphens
