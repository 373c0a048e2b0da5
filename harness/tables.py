"""Rows of figures written as text: one cell format shared by CSV, Markdown and terminal tables.

A row is a dict of column name to value; missing columns and nan are empty cells.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from typing import Any


def format_cell(value: Any) -> str:
    """A value as a table cell: None and nan empty, whole floats without a point, other floats to 4 significant digits."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, float):
        return str(int(value)) if value.is_integer() and abs(value) < 1e15 else f"{value:.4g}"
    return str(value)


def to_csv(rows: list[dict[str, Any]], columns: Sequence[str]) -> str:
    """CSV with a header of `columns`, in that order; keys of a row not in `columns` are left out."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    writer.writerows([{c: format_cell(r.get(c)) for c in columns} for r in rows])
    return buf.getvalue()


def to_markdown(rows: list[dict[str, Any]], columns: Sequence[str]) -> str:
    """A Markdown table of `columns`; '|' in a cell escaped and newlines made spaces."""

    def cell(value: Any) -> str:
        return format_cell(value).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(columns) + " |", "| " + " | ".join("---" for _ in columns) + " |"]
    lines += ["| " + " | ".join(cell(r.get(c)) for c in columns) + " |" for r in rows]
    return "\n".join(lines) + "\n"
