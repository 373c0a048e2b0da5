"""Mario: A3C agent steps per second (1 and 2 Hogwild workers, with and without ICM) against the raw
emulator frame rate measured in the same run.

A training rate is the marginal one: the wall time of a long budget minus that of a short one, over
the steps between them, so the workers' start-up (spawning, importing torch, booting the emulator)
is not counted against the step loop. No evaluation runs: only `hogwild`, the training itself.
"""

from __future__ import annotations

import functools
import time
from types import SimpleNamespace

import pytest

from algorithms import a3c, hogwild, icm
from harness.envs import mario
from harness.spec import RunSpec

from .conftest import RATES, RATIOS

pytestmark = pytest.mark.bench
FRAMES = 2000
SHORT, LONG = 50, 650  # agent steps per worker

RATIOS += [
    ("Mario A3C agent steps per worker, 1 worker / (raw frames / skip)", "a3c_1", "mario_raw_agent", ">= 0.85"),
    ("Mario A3C agent steps per worker, 2 workers / (raw frames / skip)", "a3c_2_per_worker", "mario_raw_agent", ">= 0.85"),
    ("Mario A3C, 2 workers / 1 (agent steps/s)", "a3c_2", "a3c_1", ">= 1.8"),
    # time per step ICM / A3C <= 1.3 is steps/s ICM / A3C >= 1 / 1.3
    ("Mario A3C+ICM / A3C, 1 worker (steps/s; 1/x = time per step)", "a3c-icm_1", "a3c_1", ">= 0.77"),
]


def test_raw_emulator(benchmark):
    """The emulator alone: one NES frame per call, the buttons held right (no wrappers, no reward)."""
    env = mario.make_env("none")
    env.reset(seed=0)
    nes = env.unwrapped

    def frames():
        for i in range(FRAMES):
            nes._frame_advance(0b10000000 if i % 60 < 50 else 0b10000001)  # right, sometimes with A

    benchmark.pedantic(frames, rounds=3, warmup_rounds=1)
    RATES["mario_raw_frames"] = FRAMES / benchmark.stats.stats.median if benchmark.stats else 0.0
    RATES["mario_raw_agent"] = RATES["mario_raw_frames"] / mario.Preprocess().frame_skip
    env.close()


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
def test_a3c_agent_steps(benchmark, algorithm, workers):
    short = _train(algorithm, workers, SHORT)
    long = benchmark.pedantic(_train, args=(algorithm, workers, LONG), rounds=1, iterations=1)
    rate = (LONG - SHORT) * workers / (long - short)
    RATES[f"{algorithm}_{workers}"] = rate
    if workers > 1:
        RATES[f"{algorithm}_{workers}_per_worker"] = rate / workers
    benchmark.extra_info.update(steps_per_s=rate, short_s=short, long_s=long)
