"""The learning curve's rows from the Hogwild workers' messages (algorithms/hogwild.py): which
episodes and losses belong to which evaluation point when workers report out of order."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any, Protocol

import numpy as np


class TrainFigures(Protocol):
    """What a row needs of the problem: its training figures over finished episodes."""

    def train_figures(self, episodes: list[dict[str, Any]]) -> dict[str, float]: ...


def collect(
    get: Callable[[], tuple[str, int, int, Any]],
    exited: set[int],
    workers: int,
    budget: int,
    problem: TrainFigures,
    start: tuple[int, int] = (0, 0),
) -> Iterator[tuple[int, int, bytes, dict[str, float]]]:
    """The learning curve's rows from the workers' messages (kind, rank, shared step, body), until every
    worker has exited: (step, episodes so far, weights snapshot, training figures). `start`: the shared
    step and the episodes finished where training began (a resumed run's checkpoint; 0, 0 otherwise).

    Several workers may pass the budget (each ends the segment it started); the last row is the newest of
    their snapshots and waits until all have exited, so no episode or loss comes after it (a worker stops
    only once some worker's update has passed the budget and sent its snapshot)."""
    tally = Tally(problem, finished=start[1])
    last = start[0]
    final: tuple[int, bytes] | None = None
    while len(exited) < workers:
        kind, who, step, body = get()
        if kind == "error":
            # One line for the terminal; the worker's traceback is the cause, kept in failed.json.
            raise RuntimeError(f"A3C worker {who} failed: {body.strip().splitlines()[-1]}") from WorkerError(body)
        if kind == "exit":
            exited.add(who)
        elif kind in ("update", "episode"):
            tally.add(kind, step, body)
        elif kind == "snapshot" and step >= budget:
            if final is None or step > final[0]:
                final = (step, body)
        elif kind == "snapshot" and step > last:
            last = step
            yield step, tally.upto(step), body, tally.figures()
    if final is not None and final[0] > last:
        yield final[0], tally.upto(None), final[1], tally.figures()


class Tally:
    """Training figures for the rows of the learning curve, by the shared step count each episode and
    update was counted at: a row at step S has what was counted at or before S and had not been reported
    yet. Messages of different workers can arrive out of order; a late one goes into the next row."""

    def __init__(self, problem: TrainFigures, finished: int = 0) -> None:
        self.problem = problem
        self.pending: list[tuple[int, str, Any]] = []
        self.taken: list[tuple[int, str, Any]] = []
        self.finished = finished

    def add(self, kind: str, step: int, body: Any) -> None:
        self.pending.append((step, kind, body))

    def upto(self, step: int | None) -> int:
        """Take what was counted at or before `step` (all when None); returns the episodes reported so far."""
        self.taken = [m for m in self.pending if step is None or m[0] <= step]
        self.pending = [m for m in self.pending if step is not None and m[0] > step]
        self.finished += sum(kind == "episode" for _, kind, _ in self.taken)
        return self.finished

    def figures(self) -> dict[str, float]:
        episodes = [body for _, kind, body in self.taken if kind == "episode"]
        losses = [body for _, kind, body in self.taken if kind == "update"]
        return {**self.problem.train_figures(episodes), **means(losses)}


def means(rows: list[dict[str, Any]]) -> dict[str, float]:
    keys = {k for row in rows for k in row}
    return {k: float(np.mean([row[k] for row in rows if k in row])) for k in sorted(keys)}


class WorkerError(Exception):
    """A training worker's traceback, as text (the exception itself stayed in its process)."""
