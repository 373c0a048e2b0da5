"""A pool of worker processes that outlives a dead worker and stops when asked.

Each worker runs one task at a time and serves many (torch and the simulators are imported once
per worker, not once per run). Workers are forked from multiprocessing's fork server, a clean
process that has run nothing but imports: `start_server(preload)` starts it early (so its imports
overlap the caller's own) and has it import the modules every worker needs once, instead of once
per spawned worker (about 3 s of torch each, on 2 cores a large part of a short sweep).

Tasks are packed by the cores each reserves (a run's `Resources.cpus`): the cores in use never exceed
the pool's, and a task bigger than the whole pool runs alone (`pick`).

Unlike `concurrent.futures.ProcessPoolExecutor`, whose whole pool breaks when one worker dies and
whose workers go on taking queued tasks after a Ctrl-C:

- a worker that dies (killed, out of memory) fails the one task it held; a fresh worker takes its
  place and the other tasks go on;
- workers ignore SIGINT (a terminal's Ctrl-C reaches the whole process group; the parent decides):
  when the parent is interrupted (KeyboardInterrupt, or `Interrupted` from a SIGTERM handler), no
  new task starts, every worker is stopped (SIGTERM, then SIGKILL after `STOP_S`) and the
  interruption goes on up to the caller;
- every worker also ends when the parent process is gone (harness/lifetime.py).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import traceback
from collections.abc import Callable, Hashable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from multiprocessing import forkserver
from multiprocessing.connection import Connection, wait
from typing import Any

from harness.lifetime import exit_with_parent
from harness.schedule import fits

STOP_S = 5.0  # how long a stopped worker gets to exit on SIGTERM before SIGKILL


@dataclass(frozen=True)
class Done:
    """The end of one task: `status` "ok" (`value` is its result), "error" (`value` is the
    exception's one line, `trace` its traceback) or "died" (`value` says how its worker ended)."""

    key: Hashable
    status: str
    value: Any
    trace: str = ""


def start_server(preload: Sequence[str]) -> None:
    """Start the fork server now, importing `preload` (a module that fails to import is skipped);
    a pool started without it gets a server that imports nothing, and workers that import for themselves."""
    mp.set_forkserver_preload(list(preload))
    forkserver.ensure_running()


def _serve(conn: Connection, parent: int) -> None:
    """A worker: run (fn, args) messages until told to stop (None) or the parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_with_parent(parent)
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        fn, args = message
        try:
            reply: tuple[str, Any, str] = ("ok", fn(*args), "")
        except BaseException as exc:  # a task's failure is its own, never the worker's
            reply = ("error", f"{type(exc).__name__}: {exc}", traceback.format_exc())
        try:
            conn.send(reply)
        except Exception as exc:  # an unpicklable result
            conn.send(("error", f"its result could not be sent back ({type(exc).__name__}: {exc})", ""))


@dataclass
class _Worker:
    process: Any  # multiprocessing.Process
    conn: Connection
    task: tuple[Hashable, tuple[Any, ...]] | None = None


def how_it_ended(exitcode: int | None) -> str:
    if exitcode is None:
        return "is still running"
    if exitcode < 0:
        try:
            return f"was killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"was killed by signal {-exitcode}"
    return f"exited with code {exitcode}"


def pick(queued: Sequence[int], free: int, cores: int) -> int | None:
    """Which queued task starts next, by the CPUs each reserves (`queued`, in queue order), with `free` of
    the pool's `cores` idle: the first that fits; a task bigger than the whole pool only when every core
    is idle (it runs alone); None when none may start now."""
    for i, cpus in enumerate(queued):
        if fits(cpus, free, cores):
            return i
    return None


def imap(
    fn: Callable[..., Any], tasks: list[tuple[Hashable, tuple[Any, ...]]], workers: int, cpus: Mapping[Any, int] | None = None
) -> Iterator[Done]:
    """Run `fn(*args)` for every (key, args) on up to `workers` cores; yields each task's `Done` as it
    finishes, in the order they finish. `fn` and the args must pickle. A task reserves `cpus[key]`
    cores (default 1) while it runs, and tasks start so that what they reserve never exceeds
    `workers` (`pick`: in order, the first that fits; one bigger than the pool runs alone)."""
    ctx = mp.get_context("forkserver")
    queue = list(tasks)
    size = {key: max(1, int((cpus or {}).get(key, 1))) for key, _ in tasks}
    pool: list[_Worker] = []

    def start() -> _Worker:
        ours, theirs = ctx.Pipe()
        process = ctx.Process(target=_serve, args=(theirs, os.getpid()), daemon=False, name="rrlbench-worker")
        process.start()
        theirs.close()
        return _Worker(process, ours)

    try:
        pool = [start() for _ in range(min(workers, len(tasks)))]
        while queue or any(w.task is not None for w in pool):
            for w in pool:
                free = workers - sum(size[v.task[0]] for v in pool if v.task is not None)
                if w.task is None and queue and (i := pick([size[key] for key, _ in queue], free, workers)) is not None:
                    w.task = queue.pop(i)
                    w.conn.send((fn, w.task[1]))
            busy = [w for w in pool if w.task is not None]
            ready = set(wait([w.conn for w in busy] + [w.process.sentinel for w in busy]))
            for i, w in enumerate(pool):
                if w.task is None or (w.conn not in ready and w.process.sentinel not in ready):
                    continue
                key = w.task[0]
                try:
                    status, value, trace = w.conn.recv() if w.conn.poll() else (None, None, "")
                except (EOFError, OSError):
                    status, value, trace = None, None, ""
                if status is not None:
                    w.task = None
                    yield Done(key, status, value, trace)
                    continue
                w.process.join(timeout=STOP_S)
                w.task = None
                yield Done(key, "died", f"its worker process {how_it_ended(w.process.exitcode)}")
                w.conn.close()
                pool[i] = start()
    finally:
        _stop(pool)


def _stop(pool: list[_Worker]) -> None:
    """Stop every worker: idle ones are told to, busy ones get SIGTERM (their run is left as a
    crash would leave it: resumable), then SIGKILL for any still there after STOP_S."""
    for w in pool:
        try:
            if w.task is None:
                w.conn.send(None)
            elif w.process.is_alive():
                w.process.terminate()
        except (OSError, ValueError):
            pass
    for w in pool:
        w.process.join(timeout=STOP_S)
        if w.process.is_alive():
            w.process.kill()
            w.process.join()
        w.conn.close()
