"""The pieces of the analysis's self-contained HTML pages (the study report, the sweep
report): one style sheet, tables from pandas, PNG figures inlined as base64, lists."""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

#: The pages' style sheet.
CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:24px auto;padding:0 16px;
color:#212529;line-height:1.45}
h1{font-size:1.6em}h2{font-size:1.25em;margin-top:1.8em;border-bottom:1px solid #dee2e6}
table{border-collapse:collapse;font-size:0.85em;margin:8px 0}
th,td{border:1px solid #dee2e6;padding:3px 7px;text-align:right}th{background:#f1f3f5}
td:first-child,th:first-child{text-align:left}img{max-width:100%;border:1px solid #dee2e6}
table.design td{text-align:left}
.note{color:#495057;font-size:0.9em}ul{font-size:0.9em}
"""


def table_html(df: pd.DataFrame, index: bool = True) -> str:
    """A table as HTML (4 significant digits, n/a for missing values)."""
    return df.to_html(index=index, float_format=lambda v: f"{v:.4g}", na_rep="n/a", border=0)


def image_html(path: Path | None, alt: str) -> str:
    """A PNG file as an inline image ("" when there is none)."""
    if path is None or not path.exists():
        return ""
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def list_html(items: Sequence[str]) -> str:
    """Lines as an HTML list ("none" when empty)."""
    if not items:
        return "<p class='note'>none</p>"
    return "<ul>" + "".join(f"<li>{html.escape(i)}</li>" for i in items) + "</ul>"
