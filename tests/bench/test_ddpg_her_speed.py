"""ddpg-her's training loop (baselines' DDPG + HER, 40 updates of 256 per 2 episodes) against raw physics."""

import pytest
import torch

from algorithms.ddpg_her import DDPGHERConfig, Learner, Progress, train_episode
from harness.envs import fetch

from .conftest import record

pytestmark = pytest.mark.bench
EPISODES = 10  # per round: 5 cycles of 40 updates


def test_ddpg_her_training_loop(benchmark):
    """The plugin's own loop at its defaults, with the thesis budget's buffer (20000 episodes) holding the
    episodes played so far (HER samples over the stored episodes only)."""
    torch.set_num_threads(1)
    env = fetch.make_env("sparse")
    learner = Learner(DDPGHERConfig(), env, seed=0, budget=20000)
    p = Progress()
    for _ in range(20):
        train_episode(env, learner, 0, p)

    def loop():
        for _ in range(EPISODES):
            train_episode(env, learner, 0, p)

    benchmark.pedantic(loop, rounds=3, warmup_rounds=1)
    record(benchmark, "ddpg-her_train", EPISODES * fetch.EPISODE_STEPS)
    env.close()
