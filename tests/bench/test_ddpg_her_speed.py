"""ddpg-her's training loop (SB3 DDPG + HER, 40 updates of 256 per 2 episodes) against raw physics."""

import pytest
import torch

from algorithms.ddpg_her import DDPGHERConfig, Progress, build, train_episode
from harness.envs import fetch

from .conftest import record

pytestmark = pytest.mark.bench
EPISODES = 10  # per round: 5 update rounds of 40


def test_ddpg_her_training_loop(benchmark):
    """The plugin's own loop at its defaults, past the warm-up (learning_starts), with the thesis budget's
    buffer (1e6 transitions: HER samples from every valid index of it)."""
    torch.set_num_threads(1)
    config = DDPGHERConfig()
    learner = build(config, "sparse", seed=0, budget=20000)
    p = Progress()
    while p.env_steps <= config.learning_starts:
        train_episode(learner, config, p)

    def loop():
        for _ in range(EPISODES):
            train_episode(learner, config, p)

    benchmark.pedantic(loop, rounds=3, warmup_rounds=1)
    record(benchmark, "ddpg-her_train", EPISODES * fetch.EPISODE_STEPS)
    learner.model.env.close()
