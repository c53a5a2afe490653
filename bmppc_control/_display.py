"""How results print and render in Jupyter: shared by every result type of the package."""

from __future__ import annotations

import csv
import html
import io

import numpy as np


def text_html(text: str) -> str:
    """Report lines as HTML: the first line (the verdict) in bold, the rest preformatted."""
    first, *rest = text.split("\n")
    return (f"<div><b>{html.escape(first)}</b><pre style='margin:0'>"
            + html.escape("\n".join(rest)) + "</pre></div>")


def cell(v) -> str:
    """One table cell: "-" for None or a non-finite number, yes/no, ints as they are,
    other numbers to 4 significant digits, anything else as its str."""
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return f"{v:.4g}" if np.isfinite(v) else "-"
    return str(v)


def text_table(columns: list[str], cells: list[list[str]]) -> str:
    """A padded text table: first column left-aligned, the others right-aligned."""
    rows = [columns] + cells
    widths = [max(len(row[k]) for row in rows) for k in range(len(columns))]
    lines = ["  ".join(c.rjust(w) if k else c.ljust(w) for k, (c, w) in
                       enumerate(zip(row, widths, strict=True))) for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def html_table(columns: list[str], cells: list[list[str]]) -> str:
    """The same table as HTML."""
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>"
                   for row in cells)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def csv_text(fields: list[str], rows: list[dict], path=None) -> str:
    """`rows` as CSV with the columns `fields` (None as an empty cell), written to `path`
    when given; the text is returned."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: ("" if v is None else v) for k, v in r.items()})
    text = buf.getvalue()
    if path is not None:
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text)
    return text
