"""Mario: A3C agent steps per second (1 and 2 Hogwild workers, with and without ICM) against the raw
emulator frame rate measured in the same run.

A training rate is the marginal one: the wall time of a long budget minus that of a short one, over
the steps between them, so the workers' start-up (spawning, importing torch, booting the emulator)
is not counted against the step loop. No evaluation runs: only `hogwild`, the training itself.

The machine changes speed in phases, so each round of a training benchmark is paired with a raw
emulator pass run just before its long run (pytest-benchmark's untimed `setup`: the short run, then
the raw pass). A row's ratio is the median of the per-round ratios; rows between two training
benchmarks (2 workers / 1, ICM / A3C) divide their per-round ratios to the emulator, so that each
side is judged against the phase it ran in.
"""

from __future__ import annotations

import functools
import statistics
import time
from types import SimpleNamespace

import pytest

from algorithms import a3c, hogwild, icm
from harness.envs import mario
from harness.spec import RunSpec

from .conftest import PAIRED, RATES, RATIOS, BaseBeforeEachRound

pytestmark = pytest.mark.bench
FRAMES = 1000  # NES frames in one raw pass (about 4 s here)
SHORT, LONG = 50, 650  # agent steps per worker
ROUNDS = 3  # rounds of each training benchmark, each with its own raw pass
SKIP = mario.Preprocess().frame_skip  # NES frames per agent step

RATIOS += [
    ("Mario A3C agent steps per worker, 1 worker / (raw frames / skip)", "a3c_1", "mario_raw_agent", ">= 0.85"),
    ("Mario A3C agent steps per worker, 2 workers / (raw frames / skip)", "a3c_2_per_worker", "mario_raw_agent", ">= 0.85"),
    ("Mario A3C, 2 workers / 1 (agent steps/s)", "a3c_2", "a3c_1", ">= 1.8"),
    # time per step ICM / A3C <= 1.3 is steps/s ICM / A3C >= 1 / 1.3
    ("Mario A3C+ICM / A3C, 1 worker (steps/s; 1/x = time per step)", "a3c-icm_1", "a3c_1", ">= 0.77"),
]


@pytest.fixture(scope="module")
def raw_emulator():
    """One raw pass: `FRAMES` NES frames, one per call, the buttons held right (no wrappers, no reward)."""
    env = mario.make_env("none")
    env.reset(seed=0)
    nes = env.unwrapped

    def frames() -> None:
        for i in range(FRAMES):
            nes._frame_advance(0b10000000 if i % 60 < 50 else 0b10000001)  # right, sometimes with A

    yield frames
    env.close()


def test_raw_emulator(benchmark, raw_emulator):
    benchmark.pedantic(raw_emulator, rounds=3, warmup_rounds=1)
    RATES["mario_raw_frames"] = FRAMES / benchmark.stats.stats.median if benchmark.stats else 0.0
    RATES["mario_raw_agent"] = RATES["mario_raw_frames"] / SKIP


def _train(algorithm: str, workers: int, steps: int) -> float:
    config_type = icm.ICMConfig if algorithm == "a3c-icm" else a3c.A3CConfig
    config = config_type(workers=workers)
    bonus = functools.partial(icm.make, config, "dense") if algorithm == "a3c-icm" else None
    problem = a3c.Problem("dense", config, bonus)
    spec = RunSpec(algorithm, mario.FAMILY, "dense", 0, steps=steps * workers, eval_every=steps * workers)
    start = time.perf_counter()
    for _ in hogwild.hogwild(SimpleNamespace(spec=spec, budget=spec.budget[1], tick=lambda done: None), problem):
        pass
    return time.perf_counter() - start


@pytest.mark.parametrize(("algorithm", "workers"), [("a3c", 1), ("a3c", 2), ("a3c-icm", 1)])
def test_a3c_agent_steps(benchmark, raw_emulator, algorithm, workers):
    shorts: list[float] = []  # per round: the short run's wall time
    raw = BaseBeforeEachRound(raw_emulator, FRAMES // SKIP, "mario_raw_agent")  # per round: a raw pass just before the long run

    def short_then_raw() -> None:  # untimed, before each timed long run
        shorts.append(_train(algorithm, workers, SHORT))
        raw()

    benchmark.pedantic(_train, args=(algorithm, workers, LONG), setup=short_then_raw, rounds=ROUNDS, iterations=1)
    if getattr(benchmark, "stats", None) is None:  # --benchmark-disable: one untimed round
        return
    longs = benchmark.stats.stats.data
    rates = [(LONG - SHORT) * workers / (long - short) for long, short in zip(longs, shorts, strict=True)]
    raw_agent = [raw.units / t for t in raw.times]
    ratio, base = statistics.median(r / b for r, b in zip(rates, raw_agent, strict=True)), statistics.median(raw_agent)
    name = f"{algorithm}_{workers}"
    RATES[name] = statistics.median(rates)
    PAIRED[name, raw.name] = ratio, base
    if workers > 1:
        RATES[f"{name}_per_worker"] = RATES[name] / workers
        PAIRED[f"{name}_per_worker", raw.name] = ratio / workers, base
    benchmark.extra_info.update(steps_per_s=rates, short_s=shorts, long_s=longs, raw_agent_steps_per_s=raw_agent)
