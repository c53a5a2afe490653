"""How reports render in Jupyter: shared by every result type that prints as lines."""

from __future__ import annotations

import html


def text_html(text: str) -> str:
    """Report lines as HTML: the first line (the verdict) in bold, the rest preformatted."""
    first, *rest = text.split("\n")
    return (f"<div><b>{html.escape(first)}</b><pre style='margin:0'>"
            + html.escape("\n".join(rest)) + "</pre></div>")
