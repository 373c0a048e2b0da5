"""Rows of figures written as text: one cell format shared by CSV, Markdown and terminal tables.

A row is a dict of column name to value; missing columns and nan are empty cells. Stored tables
(CSV) keep every float at full precision (the shortest text that reads back as the same float);
rounding to 4 significant digits is for printing only (Markdown, the terminal).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from typing import Any


def _sequence(value: Any, cell: Any) -> str:
    """A tuple or list of values (a cell's per-seed values) as one cell, ' ' between them; a tuple of
    such tuples (two cells' values) with ' | ' between the groups."""
    if value and all(isinstance(v, (tuple, list)) for v in value):
        return " | ".join(_sequence(v, cell) for v in value)
    return " ".join(cell(v) for v in value)


def format_cell(value: Any) -> str:
    """A value as a printed cell: None and nan empty, whole floats without a point, other floats to
    4 significant digits; a tuple or list of values space-separated."""
    if isinstance(value, (tuple, list)):
        return _sequence(value, format_cell)
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, float):
        return str(int(value)) if value.is_integer() and abs(value) < 1e15 else f"{value:.4g}"
    return str(value)


def exact_cell(value: Any) -> str:
    """A value as a stored cell: None and nan empty, whole floats without a point, other floats at
    full precision (repr: float(cell) == value); a tuple or list of values space-separated."""
    if isinstance(value, (tuple, list)):
        return _sequence(value, exact_cell)
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, float):
        return str(int(value)) if value.is_integer() and abs(value) < 1e15 else repr(float(value))
    return str(value)


def to_csv(rows: list[dict[str, Any]], columns: Sequence[str]) -> str:
    """CSV with a header of `columns`, in that order, floats at full precision (exact_cell); keys of
    a row not in `columns` are left out."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    writer.writerows([{c: exact_cell(r.get(c)) for c in columns} for r in rows])
    return buf.getvalue()


def to_markdown(rows: list[dict[str, Any]], columns: Sequence[str]) -> str:
    """A Markdown table of `columns`; '|' in a cell escaped and newlines made spaces."""

    def cell(value: Any) -> str:
        return format_cell(value).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(columns) + " |", "| " + " | ".join("---" for _ in columns) + " |"]
    lines += ["| " + " | ".join(cell(r.get(c)) for c in columns) + " |" for r in rows]
    return "\n".join(lines) + "\n"
