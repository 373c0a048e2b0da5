"""One logger for a run's metric rows: `metrics.csv`, rewritten atomically at every evaluation point.

Rewriting the whole (small) file keeps every version on disk complete and lets columns appear as
a plugin adds them. Rerun recordings join this logger in the telemetry issue.
"""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path
from typing import Any

from harness.store import atomic_write_text

LEADING = ("episode", "env_step", "wall_s")


class MetricsLog:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.rows: list[dict[str, Any]] = []
        self.columns: list[str] = list(LEADING)
        self.start = time.perf_counter()

    def log(self, row: dict[str, Any]) -> None:
        row = dict(row)
        row.setdefault("wall_s", round(time.perf_counter() - self.start, 3))
        missing = [c for c in ("episode", "env_step") if c not in row]
        if missing:
            raise ValueError(f"a metrics row needs {missing}")
        self.columns += [k for k in row if k not in self.columns]
        self.rows.append(row)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=self.columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write_text(self.path, buf.getvalue())
