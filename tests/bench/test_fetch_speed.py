"""Fetch env step rate through the harness against raw MuJoCo physics on the same model.

To compare like with like, one pass of the expert over ten episodes is recorded (the physics
state before every step, and the action taken: conftest's `trace`); the raw benchmark replays those
states with `mj_step(model, data, nstep=20)` alone, the harness benchmarks step the env with the
same actions, each round after a raw pass of its own (conftest's `BaseBeforeEachRound`).
"""

import pytest

from harness.envs import fetch

from .conftest import RAW_STEPS, BaseBeforeEachRound, record

pytestmark = pytest.mark.bench


def test_fetch_raw_physics(benchmark, raw_physics):
    benchmark.pedantic(raw_physics, rounds=7, warmup_rounds=1)
    record(benchmark, "fetch_raw_physics", RAW_STEPS)


def test_fetch_harness_step(benchmark, fetch_env, trace, raw_physics):
    def steps():
        for seed, _, actions in trace:
            fetch_env.reset(seed=seed)
            for action in actions:
                fetch_env.step(action)

    paired = BaseBeforeEachRound(raw_physics, RAW_STEPS)
    benchmark.pedantic(steps, rounds=7, warmup_rounds=1, setup=paired)
    record(benchmark, "fetch_harness_step", RAW_STEPS, paired)


def test_fetch_expert_rollout(benchmark, fetch_env, trace, raw_physics):
    def rollouts():
        for seed, _, _ in trace:
            fetch.rollout(fetch_env, fetch.expert(), seed)

    paired = BaseBeforeEachRound(raw_physics, RAW_STEPS)
    benchmark.pedantic(rollouts, rounds=7, warmup_rounds=1, setup=paired)
    record(benchmark, "fetch_expert_rollout", RAW_STEPS, paired)
