"""The behaviour-cloning training loop (one Adam update per learned step) against raw physics
(each round after a raw pass of its own: conftest's `BaseBeforeEachRound`)."""

import pytest
import torch

from algorithms.bc_policy import ReactiveNet
from algorithms.reactive_bc import SCHEDULES, head_sizes, train_episode, trainable
from harness.envs import fetch
from harness.plugin import train_seed

from .conftest import RAW_STEPS, BaseBeforeEachRound, record

pytestmark = pytest.mark.bench
EPISODES = 10


@pytest.mark.parametrize("algorithm", ["bc-e2e", "bc-separate"])
def test_bc_training_loop(benchmark, algorithm, raw_physics):
    """bc-e2e updates on every step; bc-separate's approach stage on the approach steps only."""
    torch.set_num_threads(1)
    env = fetch.make_env("sparse")
    schedule = SCHEDULES[algorithm]
    torch.manual_seed(0)
    net = ReactiveNet(head_sizes(schedule))
    stage = schedule.stages[0]
    opt = torch.optim.Adam(trainable(net, stage, False), lr=1e-4, fused=True)
    counter = iter(range(10**6))

    def loop():
        for _ in range(EPISODES):
            train_episode(env, net, opt, stage, schedule.acting(0), train_seed(0, next(counter)))

    paired = BaseBeforeEachRound(raw_physics, RAW_STEPS)
    benchmark.pedantic(loop, rounds=5, warmup_rounds=1, setup=paired)
    record(benchmark, f"{algorithm}_train", EPISODES * fetch.EPISODE_STEPS, paired)
    env.close()
