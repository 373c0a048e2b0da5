"""One logger for a run's metric rows: `metrics.csv`, rewritten atomically at every evaluation point.

Rewriting the whole (small) file keeps every version on disk complete and lets columns appear as
a plugin adds them. Rerun recordings join this logger in the telemetry issue.
"""

from __future__ import annotations

import csv
import io
import itertools
import time
from pathlib import Path
from typing import Any

from harness.store import atomic_write_text

LEADING = ("episode", "env_step", "wall_s")


class MetricsLog:
    def __init__(self, path: Path, keep_rows: int = 0, elapsed: float = 0.0) -> None:
        """A fresh log, or (resuming) the first `keep_rows` rows already in `path`, with the clock
        starting at `elapsed` seconds."""
        self.path = path
        self.rows: list[dict[str, Any]] = []
        self.columns: list[str] = list(LEADING)
        if keep_rows:
            with path.open(newline="") as f:
                reader = csv.DictReader(f)
                self.columns = list(reader.fieldnames or LEADING)
                self.rows = list(itertools.islice(reader, keep_rows))
            if len(self.rows) != keep_rows:
                raise ValueError(f"{path} has {len(self.rows)} rows, its checkpoint counted {keep_rows}")
        self.start = time.perf_counter() - elapsed

    def elapsed(self) -> float:
        return round(time.perf_counter() - self.start, 3)

    def log(self, row: dict[str, Any]) -> None:
        row = dict(row)
        row.setdefault("wall_s", self.elapsed())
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
