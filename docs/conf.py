"""Sphinx configuration for kstereo."""

import os
import sys

sys.path.insert(0, os.path.abspath(".."))

project = "kstereo"
author = "kstereo developers"
release = "0.1.0"
extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax", "sphinx.ext.viewcode"]
autodoc_typehints = "description"
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": False}
napoleon_google_docstring = True
napoleon_numpy_docstring = False
html_theme = "alabaster"
html_static_path = ["_static"]
exclude_patterns = ["_build"]
nitpicky = False
suppress_warnings = ["autodoc.import_object"]
autodoc_inherit_docstrings = False
