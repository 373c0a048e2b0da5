"""The cost of recording: the same BC run with the default recording and with none, as a ratio.

The run keeps the thesis profile's shape scaled down (an evaluation every 20 training episodes of
10 episodes; thesis: every 200 of 100), so recording 3 rollouts per evaluation point is a larger
share of the run than at thesis scale: the ratio is an upper bound of the cost there.

Runs with and without alternate (pairs), so that a busy machine slows both alike, and each pair
gives a ratio; the median pair is reported, in wall time and in this process's CPU time (all its
threads, rerun's writer threads included), which other load on the machine moves much less. The
time spent inside the logger itself (`Recording.busy_s`: opening, logging, flushing, closing) is
reported as a share of the recorded runs' wall time.
"""

import itertools
import statistics
import time

import pytest

from harness import registry, runner
from harness.resolve import resolve
from harness.spec import RunSpec
from harness.telemetry import Recording, RecordOptions

from .conftest import RATES

pytestmark = pytest.mark.bench
SPEC = RunSpec("bc-e2e", "fetch-pick-place", "sparse", seed=0, episodes=40, eval_every=20, eval_episodes=10)
PAIRS = 7


def test_bc_run_with_and_without_recording(benchmark, tmp_path, monkeypatch):
    spec, _ = resolve(SPEC, registry.load())
    stores = (str(tmp_path / f"store{i}") for i in itertools.count())
    busy: list[float] = []
    close = Recording.close

    def counting_close(self: Recording) -> None:
        close(self)
        busy.append(self.busy_s)

    monkeypatch.setattr(Recording, "close", counting_close)
    wall: dict[bool, list[float]] = {True: [], False: []}
    cpu: dict[bool, list[float]] = {True: [], False: []}
    walls: list[float] = []

    def pair() -> None:
        for recorded in (False, True):
            start, start_cpu = time.perf_counter(), time.process_time()
            out = runner.execute(spec, next(stores), record=RecordOptions() if recorded else RecordOptions(record=False))
            wall[recorded].append(time.perf_counter() - start)
            cpu[recorded].append(time.process_time() - start_cpu)
            assert out.status == "done", out.error
            if recorded:
                walls.append(out.summary["wall_s"])

    benchmark.pedantic(pair, rounds=PAIRS, warmup_rounds=1)
    if getattr(benchmark, "stats", None) is None:  # --benchmark-disable
        return
    for name, kept in (("wall", wall), ("cpu", cpu)):
        on, off = kept[True][-PAIRS:], kept[False][-PAIRS:]
        ratio = statistics.median(b / a for a, b in zip(on, off, strict=True))  # runs/s recorded over unrecorded
        RATES[f"bc_run_recorded_{name}"], RATES[f"bc_run_unrecorded_{name}"] = ratio / statistics.median(off), 1 / statistics.median(off)
        benchmark.extra_info[f"{name}_ratio"] = ratio
    RATES["logger_share_pct"] = 100 * sum(busy[-PAIRS:]) / sum(walls[-PAIRS:])
    benchmark.extra_info["logger_share_pct"] = RATES["logger_share_pct"]
