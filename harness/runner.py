"""Runs resolved specs: one in this process, or a sweep over a local process pool.

Finished runs (a valid summary.json) are skipped; a run that raises is marked failed and the sweep
goes on. Workers are spawned, not forked, so torch and MuJoCo start clean in each.
"""

from __future__ import annotations

import multiprocessing as mp
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from tqdm import tqdm

from harness import registry
from harness.envs import FAMILIES
from harness.plugin import RunContext
from harness.provenance import provenance
from harness.spec import RunSpec, resolve_config, run_id
from harness.store import METRICS, Store
from harness.telemetry import MetricsLog

TORCH_THREADS = 1  # runs are single-threaded; parallelism comes from workers


@dataclass(frozen=True)
class Outcome:
    run_id: str
    spec: RunSpec
    status: str  # "done", "skipped" (already complete) or "failed"
    summary: dict[str, Any] | None = None
    error: str | None = None


def _set_threads() -> int:
    import torch

    torch.set_num_threads(TORCH_THREADS)
    return torch.get_num_threads()


def execute(spec: RunSpec, root: str, device: str = "cpu") -> Outcome:
    """Run one resolved spec into the store at `root` (in whichever process calls it)."""
    rid = run_id(spec)
    store = Store(root)
    if (done := store.summary(rid)) is not None:
        return Outcome(rid, spec, "skipped", done)
    algo = registry.load().algorithm(spec.algorithm)
    config = resolve_config(algo, spec.config)
    threads = _set_threads()
    doc = {
        "run_id": rid,
        "spec": spec.to_dict(),
        "device": device,
        "provenance": {**provenance(), "torch_threads": threads},
    }
    run_dir = store.begin(rid, doc)
    metrics = MetricsLog(run_dir / METRICS)
    start = time.perf_counter()
    try:
        figures = algo.train(RunContext(spec=spec, config=config, run_dir=run_dir, metrics=metrics, device=device))
        missing = [k for k in ("episodes", "env_steps", *FAMILIES[spec.env].summary_keys) if k not in figures]
        if missing:
            raise RuntimeError(f"{spec.algorithm} returned no {', '.join(missing)}")
    except Exception as exc:
        error = f"{type(exc).__name__}: {exc}"
        store.fail(rid, error, traceback.format_exc())
        return Outcome(rid, spec, "failed", error=error)
    summary = {
        "run_id": rid,
        "algorithm": spec.algorithm,
        "env": spec.env,
        "reward": spec.reward,
        "seed": spec.seed,
        **figures,
        "wall_s": round(time.perf_counter() - start, 3),
    }
    store.finish(rid, summary)
    return Outcome(rid, spec, "done", summary)


def sweep(specs: list[RunSpec], root: str, workers: int = 1, device: str = "cpu", progress: bool = True) -> list[Outcome]:
    """Run every spec (duplicates once), in spec order in the result; keeps going past failures."""
    store = Store(root)
    unique = list({run_id(s): s for s in specs}.items())
    outcomes: dict[str, Outcome] = {}
    todo = []
    for rid, spec in unique:
        if (done := store.summary(rid)) is not None:
            outcomes[rid] = Outcome(rid, spec, "skipped", done)
        else:
            todo.append((rid, spec))
    bar = tqdm(total=len(todo), desc="runs", unit="run", disable=not progress or not todo, leave=False)
    if workers <= 1 or len(todo) <= 1:
        for rid, spec in todo:
            outcomes[rid] = execute(spec, root, device)
            bar.update()
    else:
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx) as pool:
            futures = {pool.submit(execute, spec, root, device): (rid, spec) for rid, spec in todo}
            for fut in as_completed(futures):
                rid, spec = futures[fut]
                try:
                    outcomes[rid] = fut.result()
                except BrokenProcessPool:
                    outcomes[rid] = Outcome(rid, spec, "failed", error="its worker process died")
                    store.fail(rid, "its worker process died", "")
                except Exception as exc:  # e.g. an unpicklable result
                    outcomes[rid] = Outcome(rid, spec, "failed", error=f"{type(exc).__name__}: {exc}")
                bar.update()
    bar.close()
    return [outcomes[rid] for rid, _ in unique]
