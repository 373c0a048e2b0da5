"""Fetch env step rate through the harness against raw MuJoCo physics on the same model.

To compare like with like, one pass of the expert over ten episodes is recorded (the physics
state before every step, and the action taken); the raw benchmark replays those states with
`mj_step(model, data, nstep=20)` alone, the harness benchmarks step the env with the same actions.
"""

import mujoco
import numpy as np
import pytest

from harness.envs import fetch
from harness.plugin import eval_seed

from .conftest import record

pytestmark = pytest.mark.bench
EPISODES = 10
STEPS = EPISODES * fetch.EPISODE_STEPS
SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


@pytest.fixture(scope="module")
def env():
    e = fetch.make_env("sparse")
    yield e
    e.close()


@pytest.fixture(scope="module")
def trace(env):
    """Per episode: its seed, the physics state before each step and the expert's action."""
    model, data = env.unwrapped.model, env.unwrapped.data
    episodes = []
    for i in range(EPISODES):
        obs, _ = env.reset(seed=eval_seed(0, i))
        controller = fetch.expert()
        controller.reset(obs)
        states, actions = [], []
        for _ in range(fetch.EPISODE_STEPS):
            state = np.empty(mujoco.mj_stateSize(model, SPEC))
            mujoco.mj_getState(model, data, state, SPEC)
            action = controller.act(obs)
            obs, *_ = env.step(action)
            states.append(state)
            actions.append(action)
        episodes.append((eval_seed(0, i), states, actions))
    return episodes


def test_fetch_raw_physics(benchmark, env, trace):
    model, data = env.unwrapped.model, env.unwrapped.data

    def physics():
        for _, states, _ in trace:
            for state in states:
                mujoco.mj_setState(model, data, state, SPEC)
                mujoco.mj_step(model, data, nstep=20)  # one env step: 20 substeps of 2 ms

    benchmark.pedantic(physics, rounds=7, warmup_rounds=1)
    record(benchmark, "fetch_raw_physics", STEPS)


def test_fetch_harness_step(benchmark, env, trace):
    def steps():
        for seed, _, actions in trace:
            env.reset(seed=seed)
            for action in actions:
                env.step(action)

    benchmark.pedantic(steps, rounds=7, warmup_rounds=1)
    record(benchmark, "fetch_harness_step", STEPS)


def test_fetch_expert_rollout(benchmark, env, trace):
    def rollouts():
        for seed, _, _ in trace:
            fetch.rollout(env, fetch.expert(), seed)

    benchmark.pedantic(rollouts, rounds=7, warmup_rounds=1)
    record(benchmark, "fetch_expert_rollout", STEPS)
