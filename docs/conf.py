"""Sphinx configuration: builds offline (no intersphinx), warnings are errors in CI."""

import shutil
import sys
from pathlib import Path

import bmppc_control

sys.path.insert(0, str(Path(__file__).parent / "_ext"))
import offline_mathjax  # noqa: E402  (docs/_ext, beside this file)

project = "bmppc_control"
author = "bmppc_control developers"
release = version = bmppc_control.__version__
copyright = "2026, bmppc_control developers"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_nb",
    "offline_mathjax",
]
myst_enable_extensions = ["dollarmath", "amsmath"]
autosummary_generate = True
autodoc_typehints = "none"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
nb_execution_mode = "auto"          # the committed notebooks carry no outputs: run them all
nb_execution_timeout = 300
nb_execution_raise_on_error = True
html_theme = "pydata_sphinx_theme"
html_title = "bmppc_control"
html_theme_options = {"navigation_with_keys": False}
exclude_patterns = ["_build", "**.ipynb_checkpoints"]
suppress_warnings = ["mystnb.unknown_mime_type"]

# Math renders offline: MathJax 2.7 from the jupyter-server-mathjax package is
# copied into _static instead of loading a CDN at view time. That package ships
# the STIX-Web fonts only, so the config (docs/_ext/offline_mathjax.py) selects
# them; the extension warns (an error under -W) if a file MathJax would request is
# not there, and tests/test_docs_mathjax.py checks the same.
html_static_path = [str(offline_mathjax.STATIC_DIR)]
mathjax_path = offline_mathjax.MATHJAX_PATH
myst_update_mathjax = False         # its MathJax-3 options do not apply to MathJax 2
mathjax2_config = offline_mathjax.MATHJAX2_CONFIG

# The notebooks live in ../notebooks (where pytest --nbmake runs them); copy them
# into the source tree so that myst-nb executes and renders them.
_here = Path(__file__).parent
(_here / "examples").mkdir(exist_ok=True)
for nb in sorted((_here.parent / "notebooks").glob("*.ipynb")):
    shutil.copy2(nb, _here / "examples" / nb.name)
