"""The local pool packs runs by the CPUs each reserves: never more than `--workers` at once, and a run
bigger than the pool alone (harness/pool.py `pick`, `imap`; a real sweep through the CLI)."""

from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path

import pytest

from conftest import cli
from harness import pool


def test_pick_takes_the_first_queued_task_that_fits_and_a_bigger_than_the_pool_one_only_alone():
    assert pool.pick([1, 1], free=2, cores=2) == 0
    assert pool.pick([2, 1], free=1, cores=2) == 1  # the 2-CPU task waits; the 1-CPU one behind it fits
    assert pool.pick([2], free=1, cores=2) is None
    assert pool.pick([2], free=2, cores=2) == 0
    assert pool.pick([3, 1], free=1, cores=2) == 1
    assert pool.pick([3, 1], free=2, cores=2) == 0
    assert pool.pick([3], free=1, cores=2) is None
    assert pool.pick([3], free=2, cores=2) == 0  # bigger than the pool: alone, on all of it
    assert pool.pick([], free=2, cores=2) is None


def hold(path: str, seconds: float) -> str:
    """A pool task: record (pid, start, end) of itself into `path`."""
    start = time.monotonic()
    time.sleep(seconds)
    Path(path).write_text(json.dumps([os.getpid(), start, time.monotonic()]))
    return path


def overlapping(spans: dict[str, tuple[float, float]], key: str) -> list[str]:
    a, b = spans[key]
    return [k for k, (c, d) in spans.items() if k != key and c < b and a < d]


def most_at_once(spans: dict[str, tuple[float, float]], cpus: dict[str, int]) -> int:
    """The most CPUs reserved at any moment (at each start, the tasks running then)."""
    return max(sum(cpus[k] for k, (c, d) in spans.items() if c <= a < d) for a, _ in spans.values())


def test_the_pool_never_runs_more_cpus_than_its_cores_and_a_bigger_task_alone(tmp_path):
    cpus = {"one-a": 1, "two": 2, "one-b": 1, "one-c": 1, "three": 3, "one-d": 1}
    tasks = [(key, (str(tmp_path / key), 0.6)) for key in cpus]
    done = list(pool.imap(hold, tasks, 2, cpus))
    assert sorted(d.key for d in done) == sorted(cpus) and {d.status for d in done} == {"ok"}, done
    spans = {key: tuple(json.loads((tmp_path / key).read_text())[1:]) for key in cpus}
    assert overlapping(spans, "two") == [] and overlapping(spans, "three") == [], spans
    fitting = {k: v for k, v in spans.items() if k != "three"}  # (three, alone, holds all 2 of the pool's cores)
    assert most_at_once(fitting, cpus) == 2, sorted(spans.items(), key=lambda x: x[1])
    # Two 1-CPU tasks did share the pool (packing, not one at a time).
    assert any(overlapping(spans, key) for key in ("one-a", "one-b", "one-c", "one-d")), spans


SWEEP = """name = "packed"
seeds = 2
[[grid]]
algorithms = ["random"]
env = "cartpole"
rewards = ["dense"]
[[grid]]
algorithms = ["a3c"]
env = "cartpole"
rewards = ["dense"]
[grid.variants]
w1 = { workers = 1 }
w2 = { workers = 2 }
[profiles.quick]
steps = 1000
eval_every = 1000
[profiles.quick.algorithms]
random = { steps = 20000, eval_every = 20000 }
a3c = { eval_episodes = 1 }
"""


def spans(store: Path) -> dict[str, tuple[float, float]]:
    """Each run's time in the store: spec.json written as it began, summary.json as it ended."""
    out = {}
    for folder in (store / "runs").iterdir():
        out[folder.name] = ((folder / "spec.json").stat().st_mtime, (folder / "summary.json").stat().st_mtime)
    return out


@pytest.mark.slow
def test_a_local_sweep_with_two_workers_never_runs_an_a3c_run_beside_another(tmp_path):
    exp = tmp_path / "packed.toml"
    exp.write_text(SWEEP)
    out = cli("reproduce", str(exp), "--workers", "2", "--results", str(tmp_path / "r"), "--no-report")
    assert out.returncode == 0, out.stderr
    assert "6 ran, 0 already complete, 0 failed" in out.stdout
    rows = list(csv.DictReader((tmp_path / "r" / "tables" / "packed" / "runs.csv").open()))
    runs = spans(tmp_path / "r")
    a3c = {r["run_id"]: r["algorithm"] for r in rows if r["algorithm"].startswith("a3c")}
    assert sorted(a3c.values()) == ["a3c:w1", "a3c:w1", "a3c:w2", "a3c:w2"]
    for rid in a3c:  # 1 worker + the evaluating process: 2 CPUs, the whole pool; 2 workers: 3, more than it
        assert overlapping(runs, rid) == [], runs
    for rid, label in a3c.items():
        alone = f"note: {rid}: it reserves 3 CPUs, more than the 2 the sweep may use (--workers): it ran alone, on 2"
        assert (alone in out.stderr) == (label == "a3c:w2"), out.stderr
    randoms = [r["run_id"] for r in rows if r["algorithm"] == "random"]
    assert overlapping(runs, randoms[0]) == [randoms[1]], runs  # the two 1-CPU runs shared the pool
