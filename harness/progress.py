"""How far each run is: the progress.json a run rewrites as it goes, and the sweep's live display of them.

Each run rewrites its `progress.json` (`ProgressFile`, through `ctx.tick` and `ctx.log`); the sweep reads those
files from the run folders, so the display is the same whichever executor runs the runs (a local
pool, or Ray nodes sharing the results folder). A run on a Ray node that does not see the results folder
leaves no progress.json there: the display shows it when its folder comes back, its start and finish lines
together with the run's own wall time, and counts it as queued until then. On a terminal the lines are redrawn in place every
second; elsewhere (CI logs, a pipe) each run gets one plain `start` line and one `finish` line.
"""

from __future__ import annotations

import json
import math
import numbers
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from harness.atomic import atomic_write_text, read_json
from harness.envs import FAMILIES
from harness.spec import RunSpec
from harness.store import PROGRESS, Store, budget_column

REFRESH_S = 1.0  # how often the display reads the progress files


class ProgressFile:
    """A run's progress.json: budget units done of the total, the last evaluation figure and the time,
    rewritten at most every `every` seconds; the sweep's display (below) reads it."""

    def __init__(self, path: Path, unit: str, total: int, figure: str, done: int = 0, every: float = 2.0) -> None:
        self.path, self.unit, self.total, self.figure_name, self.every = path, unit, total, figure, every
        self.started, self.done_at_start = time.time(), done
        self.last_write = -math.inf
        self.figure: tuple[str, float] | None = None
        self.update(done, force=True)

    def update(self, done: int, figure: float | None = None, force: bool = False) -> None:
        if figure is not None:
            self.figure = (self.figure_name, float(figure))
        now = time.monotonic()
        if not force and now - self.last_write < self.every:
            return
        self.last_write = now
        doc = {
            "unit": self.unit, "done": int(done), "total": self.total, "wall_s": round(time.time() - self.started, 3),
            "started": self.started, "done_at_start": self.done_at_start, "figure": list(self.figure) if self.figure else None,
        }  # fmt: skip
        try:
            atomic_write_text(self.path, json.dumps(doc))
        except OSError:  # progress is for the eye only: a full disk must not fail the run here
            pass

    def row(self, row: dict[str, Any]) -> None:
        """An evaluation point: its budget count and headline figure, written now."""
        done = row.get(budget_column(self.unit))
        value = row.get(self.figure_name)
        figure = float(value) if isinstance(value, numbers.Real) and math.isfinite(float(value)) else None
        self.update(int(float(done)) if isinstance(done, numbers.Real) else 0, figure, force=True)


@dataclass(frozen=True)
class RunProgress:
    """What a run's progress.json says: `done` of `total` budget units after `wall_s` seconds."""

    unit: str
    done: int
    total: int
    wall_s: float
    started: float  # time.time() when this attempt began (an older attempt's file is not this sweep's)
    done_at_start: int = 0  # a resumed run's units done before this attempt
    figure: tuple[str, float] | None = None  # the last evaluation point's headline figure

    @property
    def rate(self) -> float:
        """Budget units a second in this attempt (0 until it has done any)."""
        elapsed = time.time() - self.started
        return (self.done - self.done_at_start) / elapsed if elapsed > 0 else 0.0

    @property
    def eta_s(self) -> float | None:
        rate = self.rate
        return (self.total - self.done) / rate if rate > 0 else None


def read_progress(folder: Path) -> RunProgress | None:
    """A run folder's progress.json, or None if it has none (or an unreadable one)."""
    doc = read_json(folder / PROGRESS)
    if not isinstance(doc, dict):
        return None
    try:
        figure = doc.get("figure")
        return RunProgress(
            str(doc["unit"]),
            int(doc["done"]),
            int(doc["total"]),
            float(doc["wall_s"]),
            float(doc["started"]),
            int(doc.get("done_at_start", 0)),
            (str(figure[0]), float(figure[1])) if figure else None,
        )
    except (KeyError, TypeError, ValueError, IndexError):
        return None


def duration(seconds: float | None) -> str:
    """1h02m, 4m05s, 12s; '?' when unknown."""
    if seconds is None:
        return "?"
    s = int(round(seconds))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


def name(spec: RunSpec) -> str:
    return f"{spec.label} {spec.env}/{spec.reward} seed {spec.seed}"


def run_line(spec: RunSpec, p: RunProgress) -> str:
    """`a3c cartpole/dense seed 0  45000/100000 steps (45%)  return_mean=212.3  380 steps/s  ETA 2m25s`"""
    share = f"{100 * p.done / p.total:.0f}%" if p.total else "?"
    figure = f"  {p.figure[0]}={p.figure[1]:.4g}" if p.figure else ""
    return f"{name(spec)}  {p.done}/{p.total} {p.unit} ({share}){figure}  {p.rate:.3g} {p.unit}/s  ETA {duration(p.eta_s)}"


class SweepDisplay:
    """Live progress of a sweep's runs `todo` (run id, spec) in the store at `root`.

    Use as a context manager around the sweep and call `finished(run_id, status, summary)` as each
    run ends. `live` (default: whether `stream` is a terminal) picks redrawn lines or plain ones.
    """

    def __init__(self, todo: list[tuple[str, RunSpec]], root: Path, workers: int, stream: TextIO | None = None, live: bool | None = None):
        self.specs = dict(todo)
        self.store = Store(root)
        self.workers = max(1, workers)
        self.stream = stream or sys.stderr
        self.live = self.stream.isatty() if live is None else live
        self.begun = time.time()
        self.running: dict[str, RunProgress] = {}
        self.ended: dict[str, str] = {}
        self.durations: list[float] = []
        self.drawn = 0  # lines of the live block on screen
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._poll, daemon=True)

    def __enter__(self) -> SweepDisplay:
        if self.specs:
            self.thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout=5)
        with self.lock:
            self._clear()

    def _poll(self) -> None:
        while not self.stop.wait(REFRESH_S):
            self.refresh()

    def refresh(self) -> None:
        """Read the progress files of the runs not yet ended; print what changed."""
        with self.lock:
            for rid, spec in self.specs.items():
                if rid in self.ended:
                    continue
                p = read_progress(self.store.run_dir(rid))
                if p is None or p.started < self.begun - 1:  # none yet, or an earlier attempt's
                    continue
                if rid not in self.running and not self.live:
                    self._write(f"start  {name(spec)} ({rid})")
                self.running[rid] = p
            if self.live:
                self._draw()

    def finished(self, run_id: str, status: str, summary: dict[str, Any] | None = None, error: str | None = None) -> None:
        with self.lock:
            p = self.running.pop(run_id, None)
            spec = self.specs.get(run_id)
            if spec is None or run_id in self.ended:
                return
            self.ended[run_id] = status
            if p is None and not self.live:  # it ended before the display saw it start
                self._write(f"start  {name(spec)} ({run_id})")
            took = time.time() - p.started if p else None
            if took is None and summary and isinstance(summary.get("wall_s"), (int, float)):  # a run whose progress.json the
                took = float(summary["wall_s"])  # display never saw (on a node without the results folder): its own time
            if took is not None and status == "done":
                self.durations.append(took)
            what, figure = status, FAMILIES[spec.env].headline[0] if spec.env in FAMILIES else ""
            if status == "done" and summary and isinstance(summary.get(figure), (int, float)):
                what += f", {figure}={float(summary[figure]):.4g}"
            elif error:
                what += f": {error}"
            self._clear()
            self._write(f"finish {name(spec)}: {what} in {duration(took)} | {self.sweep_line()}")
            if self.live:
                self._draw()

    def sweep_line(self) -> str:
        """`sweep: 3/8 done, 2 running, 0 failed, 3 queued, ETA 6m10s`"""
        done = sum(s == "done" for s in self.ended.values())
        failed = sum(s == "failed" for s in self.ended.values())
        queued = len(self.specs) - len(self.ended) - len(self.running)
        counts = f"{done}/{len(self.specs)} done, {len(self.running)} running, {failed} failed, {queued} queued"
        return f"sweep: {counts}, ETA {duration(self.eta_s())}"

    def eta_s(self) -> float | None:
        """The running runs' remaining time plus the queued runs' expected durations, over the workers.

        A run's expected duration is the mean of the finished ones', else of the running ones'
        projections; a run too new to have a rate is expected to take that long in all."""
        now = time.time()
        queued = len(self.specs) - len(self.ended) - len(self.running)
        projected = self.durations or [now - p.started + p.eta_s for p in self.running.values() if p.eta_s is not None]
        each = sum(projected) / len(projected) if projected else None
        left = 0.0
        for p in self.running.values():
            if p.eta_s is not None:
                left += p.eta_s
            elif each is not None:
                left += max(0.0, each - (now - p.started))
            else:
                return None
        if queued and each is None:
            return None
        return (left + queued * (each or 0.0)) / self.workers

    def _draw(self) -> None:
        lines = [run_line(self.specs[rid], p) for rid, p in self.running.items()] + [self.sweep_line()]
        self._clear()
        self.stream.write("".join(f"{line}\x1b[K\n" for line in lines))
        self.stream.flush()
        self.drawn = len(lines)

    def _clear(self) -> None:
        if self.live and self.drawn:
            self.stream.write(f"\x1b[{self.drawn}F\x1b[J")
            self.drawn = 0

    def _write(self, line: str) -> None:
        self.stream.write(line + "\n")
        self.stream.flush()
