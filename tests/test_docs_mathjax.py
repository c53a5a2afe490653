"""The docs' offline MathJax asks only for files that jupyter-server-mathjax ships.

Static checks, no browser: ``docs/_ext/offline_mathjax.py`` lists the files the
configured MathJax 2.7 (config, output jax, fonts, menus) would request, and these
tests check that the static directory ``docs/conf.py`` copies into ``_static`` holds
them all. MathJax's defaults (the TeX fonts) would make every page show "File
failed to load: .../fonts/TeX/fontdata.js" in a browser.
"""

import ast
import importlib.util
from pathlib import Path

import pytest

if importlib.util.find_spec("jupyter_server_mathjax") is None:
    pytest.skip("jupyter-server-mathjax (the docs extra) is not installed",
                allow_module_level=True)

DOCS = Path(__file__).parent.parent / "docs"


def _load():
    spec = importlib.util.spec_from_file_location(
        "offline_mathjax", DOCS / "_ext" / "offline_mathjax.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


mj = _load()


def test_every_file_the_configured_mathjax_requests_is_shipped():
    assert mj.missing_files() == []
    required, preloaded = mj.required_files()
    fonts = "jax/output/HTML-CSS/fonts/STIX-Web"
    for name in ("MathJax.js", "config/TeX-AMS-MML_HTMLorMML-full.js", f"{fonts}/fontdata.js",
                 f"{fonts}/fontdata-extra.js", f"{fonts}/Main/Regular/Main.js",
                 "fonts/HTML-CSS/STIX-Web/woff/STIXMathJax_Main-Regular.woff",
                 "fonts/HTML-CSS/STIX-Web/woff/STIXMathJax_DoubleStruck-Regular.woff",
                 "extensions/TeX/boldsymbol.js", "extensions/HelpDialog.js",
                 "jax/element/mml/optable/BasicLatin.js"):
        assert name in required
    assert sum(f.endswith(".woff") for f in required) > 50
    assert "jax/output/HTML-CSS/jax.js" in preloaded


def test_the_check_catches_mathjax_defaults():
    """MathJax's defaults, the config before the fix: TeX fonts, the renderer menu."""
    tex2jax_only = {"tex2jax": mj.MATHJAX2_CONFIG["tex2jax"]}
    missing = mj.missing_files(config=tex2jax_only)
    for name in ("jax/output/HTML-CSS/fonts/TeX/fontdata.js",    # webFont and preferredFont
                 "jax/output/HTML-CSS/fonts/STIX/fontdata.js",   # a locally installed STIX
                 "jax/output/HTML-CSS/imageFonts.js",            # imageFont
                 "jax/output/SVG/jax.js", "jax/output/CommonHTML/jax.js",  # renderer menu
                 "fonts/HTML-CSS/TeX/otf/MathJax_AMS-Regular.otf"):  # NativeMML CSS, \mathbb
        assert name in missing
    no_css_override = {k: v for k, v in mj.MATHJAX2_CONFIG.items() if k != "NativeMML"}
    assert mj.missing_files(config=no_css_override) == sorted(
        f"fonts/HTML-CSS/TeX/otf/MathJax_{name}.otf"
        for name in ("AMS-Regular", "Caligraphic-Bold", "Caligraphic-Regular",
                     "Fraktur-Bold", "Fraktur-Regular", "Script-Regular"))
    assert "config/TeX-AMS_SVG.js" in mj.missing_files(mathjax_path="MathJax.js?config=TeX-AMS_SVG")


def test_conf_uses_the_checked_configuration():
    """docs/conf.py takes its MathJax settings from the module checked above."""
    tree = ast.parse((DOCS / "conf.py").read_text())
    assigned = {t.id: ast.unparse(node.value) for node in tree.body
                if isinstance(node, ast.Assign) for t in node.targets if isinstance(t, ast.Name)}
    assert assigned["mathjax_path"] == "offline_mathjax.MATHJAX_PATH"
    assert assigned["mathjax2_config"] == "offline_mathjax.MATHJAX2_CONFIG"
    assert assigned["html_static_path"] == "[str(offline_mathjax.STATIC_DIR)]"
    assert "'offline_mathjax'" in assigned["extensions"]
    assert (mj.STATIC_DIR / "MathJax.js").is_file()
