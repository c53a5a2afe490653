"""Offline MathJax 2.7 for the docs, from the ``jupyter-server-mathjax`` package.

The package ships MathJax 2.7 with the HTML-CSS and SVG output fonts for
STIX-Web only: no ``fonts/TeX``, no ``jax/output/SVG/jax.js`` nor
``jax/output/CommonHTML``. MathJax's HTML-CSS defaults (``webFont: "TeX"``,
``imageFont: "TeX"``, local ``["STIX", "TeX"]``) make a browser ask for
``jax/output/HTML-CSS/fonts/TeX/fontdata.js`` and show "File failed to load",
so :data:`MATHJAX2_CONFIG` pins the STIX-Web web font, turns the local and
image fonts off and hides the renderer menu (whose SVG/CommonHTML entries
would load files that are not shipped).

:func:`missing_files` lists, without a browser, the files that configuration
would request and the static directory lacks. The extension runs it when the
build starts (a warning, an error under ``-W``) and ``tests/test_docs_mathjax.py``
runs it in the test suite. It also gives this site its own MathJax menu cookie,
so a renderer picked on another MathJax 2 site of the same host (a Jupyter
notebook on localhost, say) is not applied here.
"""

from __future__ import annotations

import re
from importlib.util import find_spec
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

#: MathJax 2.7 as jupyter-server-mathjax installs it (found without importing
#: the package, which would import jupyter_server).
_SPEC = find_spec("jupyter_server_mathjax")
if _SPEC is None:
    raise ImportError("the docs need jupyter-server-mathjax: pip install '.[docs]'")
STATIC_DIR = Path(_SPEC.submodule_search_locations[0]) / "static"

#: ``mathjax_path``, relative to ``_static`` (where Sphinx copies STATIC_DIR).
MATHJAX_PATH = "MathJax.js?config=TeX-AMS-MML_HTMLorMML-full"

#: ``mathjax2_config``: Sphinx writes it into ``MathJax.Hub.Config(...)``.
MATHJAX2_CONFIG = {
    "tex2jax": {"inlineMath": [["\\(", "\\)"]], "displayMath": [["\\[", "\\]"]],
                "processEscapes": True},
    # The only font jupyter-server-mathjax ships. No local fonts (a STIX font
    # installed on the viewer's machine would load fonts/STIX/fontdata.js) and no
    # image fonts (fonts/HTML-CSS/TeX/png).
    "HTML-CSS": {"availableFonts": [], "preferredFont": None, "webFont": "STIX-Web",
                 "imageFont": None},
    # The renderer menu offers outputs whose jax.js is not shipped.
    "MathMenu": {"showRenderer": False, "showFontMenu": False},
    # The NativeMML output is preloaded (for MathPlayer) and its CSS also styles the
    # hidden assistive MathML: its font variants (\mathbb, \mathcal, ...) fall back
    # to web fonts in fonts/HTML-CSS/TeX/otf, which is not shipped. Local fonts only.
    "NativeMML": {"styles": {
        f'[{attr}="{name}"]': {"font-family": family} for attr, name, family in (
            ("class", "MJX-tex-oldstyle", "MathJax_Caligraphic"),
            ("class", "MJX-tex-oldstyle-bold", "MathJax_Caligraphic"),
            ("class", "MJX-tex-caligraphic", "MathJax_Caligraphic"),
            ("class", "MJX-tex-caligraphic-bold", "MathJax_Caligraphic"),
            ("mathvariant", "double-struck", "MathJax_AMS"),
            ("mathvariant", "script", "MathJax_Script"),
            ("mathvariant", "fraktur", "MathJax_Fraktur"),
            ("mathvariant", "bold-script", "MathJax_Script"),
            ("mathvariant", "bold-fraktur", "MathJax_Fraktur"))}},
}

#: MathJax's own defaults for what MATHJAX2_CONFIG does not set.
_DEFAULTS = {
    "HTML-CSS": {"availableFonts": ["STIX", "TeX"], "preferredFont": "TeX", "webFont": "TeX",
                 "imageFont": "TeX"},
    "SVG": {"font": "TeX"},
    "MathMenu": {"showRenderer": True, "showFontMenu": False},
}
#: The outputs the renderer menu can switch to.
_MENU_RENDERERS = ("HTML-CSS", "CommonHTML", "PreviewHTML", "NativeMML", "SVG", "PlainSource")
_COOKIE_PREFIX = "bmppc-docs-mjx"
_JS_STRING = re.compile(r"""["']([^"'\s]+\.js)["']""")
_WEB_FACE = re.compile(r'"font-family":"([\w-]+-WEB)"[^{}]*?src:"url\(\'"\+n\+"/([\w-]+\.otf)')
_FAMILY_RULE = re.compile(r'\'(\[[\w-]+="[\w-]+"\])\':\{"font-family":"([^"]+)"')
_MATHJAX_PATH = re.compile(r"""["'](\[(?:MathJax|a11y)\]/[^"'\s]+\.js)["']""")


def _setting(config: dict, jax: str, key: str):
    return config.get(jax, {}).get(key, _DEFAULTS[jax][key])


def _local(path: str) -> str:
    """A ``[MathJax]/...`` or ``[a11y]/...`` path, relative to the MathJax root."""
    return path.replace("[MathJax]/", "").replace("[a11y]/", "extensions/a11y/")


def _outputs(combined: str) -> list[str]:
    """The output jax the combined configs preload."""
    found = re.findall(r"\[MathJax\]/jax/output/([\w-]+)/jax\.js", combined)
    return list(dict.fromkeys(found))


def _font_files(static: Path, jax_dir: str, font: str) -> set[str]:
    """fontdata.js of an output's font and every file it and its files load."""
    font_dir = f"jax/output/{jax_dir}/fonts/{font}"
    wanted, todo = set(), ["fontdata.js"]
    while todo:
        name = todo.pop()
        if name in wanted:
            continue
        wanted.add(name)
        path = static / font_dir / name
        if path.is_file():
            text = path.read_text("utf-8")
            todo += [ref.lstrip("/") for ref in _JS_STRING.findall(text)]
            # delimiters marked {load: "extra"} load fontdata-extra.js
            todo += [f"fontdata-{part}.js" for part in re.findall(r'load:"(\w+)"', text)]
    return {f"{font_dir}/{name}" for name in wanted}


def _web_font_files(static: Path, font: str) -> set[str]:
    """The woff files HTML-CSS's ``@font-face`` rules point to for a web font.

    Each family in ``FONTDATA.FONTS`` is named like ``STIXMathJax_Main-bold-italic``;
    HTML-CSS's ``fontFace`` maps it to ``STIXMathJax_Main-BoldItalic.woff`` and
    browsers fetch ``fonts/HTML-CSS/<font>/woff/<that>`` (an ``.otf`` URL follows it
    as a fallback for browsers without woff).
    """
    fontdata = static / f"jax/output/HTML-CSS/fonts/{font}/fontdata.js"
    if not fontdata.is_file():
        return set()
    text = fontdata.read_text("utf-8")
    fonts = text[text.find("FONTS:{"):]
    families = re.findall(r"""["']?([\w-]+)["']?:["'][^"']+\.js["']""", fonts[:fonts.find("}")])
    files = set()
    for family in families:
        name = family.replace("-b", "-B").replace("-i", "-I").replace("-Bold-", "-Bold")
        if "-" not in name:
            name += "-Regular"
        files.add(f"fonts/HTML-CSS/{font}/woff/{name}.woff")
    return files


def _native_mml_font_files(combined: str, config: dict) -> set[str]:
    """The ``.otf`` files NativeMML's CSS rules (as ``config`` overrides them) point to.

    NativeMML declares ``@font-face`` rules for ``MathJax_*-WEB`` families with
    ``src: url(fontDir + "/HTML-CSS/TeX/otf/<file>.otf")``; a browser fetches one when a
    rendered element's ``font-family`` list reaches its family.
    """
    base = re.search(r'fileURL\(MathJax\.OutputJax\.fontDir\+"([^"]+)"\)', combined)
    if not base:
        return set()
    faces = {}
    for family, file in _WEB_FACE.findall(combined):
        faces.setdefault(family, set()).add(f"fonts{base.group(1)}/{file}")
    overrides = config.get("NativeMML", {}).get("styles", {})
    files = set()
    for selector, families in _FAMILY_RULE.findall(combined):
        families = overrides.get(selector, {}).get("font-family", families)
        for family in families.split(","):
            files |= faces.get(family.strip(), set())
    return files


def required_files(static: Path = STATIC_DIR, mathjax_path: str = MATHJAX_PATH,
                   config: dict = MATHJAX2_CONFIG) -> tuple[set[str], set[str]]:
    """``(required, preloaded)``: the files MathJax would request, relative to ``static``,
    and those its combined configuration files already hold (not fetched)."""
    url = urlsplit(mathjax_path)
    names = [n for arg in parse_qs(url.query).get("config", []) for n in arg.split(",") if n]
    required = {url.path} | {f"config/{name}.js" for name in names}
    combined = "".join((static / f).read_text("utf-8") for f in sorted(required)
                       if f.startswith("config/") and (static / f).is_file())
    loader = static / url.path
    preloaded = set()
    for block in re.findall(r"Preloading\((.*?)\)", combined, re.S):
        preloaded |= {_local(p) for p in _MATHJAX_PATH.findall(block)}
    # the files MathJax.js and the combined configs load or offer to load (menus,
    # dialogs, TeX autoloads)
    text = combined + (loader.read_text("utf-8") if loader.is_file() else "")
    required |= {_local(p) for p in _MATHJAX_PATH.findall(text)}
    # TeX macros that autoload their extension, e.g. \bbox: ["Extension", "bbox"]
    required |= {f"extensions/TeX/{name}.js"
                 for name in re.findall(r'\["Extension","([\w-]+)"\]', combined)}
    # MathML operator tables, loaded per Unicode block: [32, 127, b.REL, "BasicLatin"]
    required |= {f"jax/element/mml/optable/{name}.js"
                 for name in re.findall(r'\[\d+,\d+,\w+\.\w+,"(\w+)"\]', combined)}
    outputs = _outputs(combined)
    if _setting(config, "MathMenu", "showRenderer"):
        outputs += [out for out in _MENU_RENDERERS if out not in outputs]
    for out in outputs:
        required |= {f"jax/output/{out}/config.js", f"jax/output/{out}/jax.js"}
    if "HTML-CSS" in outputs:
        local = list(_setting(config, "HTML-CSS", "availableFonts"))
        if _setting(config, "HTML-CSS", "preferredFont"):
            local.append(_setting(config, "HTML-CSS", "preferredFont"))
        for font in dict.fromkeys(local):   # whichever the viewer has installed
            required |= _font_files(static, "HTML-CSS", font)
        web = _setting(config, "HTML-CSS", "webFont")
        if web:
            required |= _font_files(static, "HTML-CSS", web) | _web_font_files(static, web)
        image = _setting(config, "HTML-CSS", "imageFont")
        if image:
            required |= {"jax/output/HTML-CSS/imageFonts.js",
                         f"fonts/HTML-CSS/{image}/png/imagedata.js"}
    if "NativeMML" in outputs:
        required |= _native_mml_font_files(combined, config)
    if "SVG" in outputs:
        required |= _font_files(static, "SVG", _setting(config, "SVG", "font"))
    return required, preloaded


def missing_files(static: Path = STATIC_DIR, mathjax_path: str = MATHJAX_PATH,
                  config: dict = MATHJAX2_CONFIG) -> list[str]:
    """The files MathJax would request that ``static`` lacks, sorted."""
    required, preloaded = required_files(static, mathjax_path, config)
    return sorted(f for f in required - preloaded if not (static / f).is_file())


def _check(app) -> None:
    """At the start of a build: warn if the MathJax in ``html_static_path`` lacks files."""
    from sphinx.util import logging

    if str(STATIC_DIR) not in map(str, app.config.html_static_path):
        return
    missing = missing_files(STATIC_DIR, app.config.mathjax_path, app.config.mathjax2_config or {})
    if missing:
        logging.getLogger(__name__).warning(
            "offline MathJax in %s would fail to load %d file(s): %s",
            STATIC_DIR, len(missing), ", ".join(missing[:10]))


def _cookie(app, pagename, templatename, context, doctree) -> None:
    """Before MathJax.js on every page that loads it: this site's own menu cookie."""
    if app.builder.format == "html" and (context.get("has_maths_elements")
                                         or app.registry.html_assets_policy == "always"):
        app.builder.add_js_file("", type="text/x-mathjax-config", priority=400,
                                body=f'MathJax.HTML.Cookie.prefix = "{_COOKIE_PREFIX}";')


def setup(app):
    app.connect("builder-inited", _check)
    app.connect("html-page-context", _cookie)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
