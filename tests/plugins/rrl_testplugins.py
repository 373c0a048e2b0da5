"""Test-only plugins, declared through a dist-info entry point as a third-party package would.

`counter` needs no simulator (fast tests of the machinery); `flaky` plays the real expert but
raises for seed 1, to show a sweep continues past a failed run; `a3c-faulty` is real A3C on Mario
whose worker `fault_rank` raises or kills itself after `fault_after` agent steps; `crashy` records
real expert rollouts at a few evaluation points, then raises in the middle of a recorded rollout;
`imager` records `frames` incompressible images after each evaluation point (a recording that fills a disk).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from algorithms import a3c
from baselines.policies import play
from harness.envs import fetch
from harness.plugin import Algorithm, RunContext, eval_seed


@dataclass(frozen=True)
class CounterConfig:
    lr: float = 0.1
    layers: int = 2
    freeze: bool = False
    tag: str = "x"
    delay: float = 0.0  # seconds of sleep per episode: a run that takes time, without a simulator


def count(ctx: RunContext) -> dict:
    rng = np.random.default_rng(ctx.spec.seed)
    episodes = ctx.spec.episodes or 1
    every = ctx.spec.eval_every or episodes
    value = 0.0
    for ep in range(1, episodes + 1):
        value += ctx.config.lr * rng.random()
        time.sleep(ctx.config.delay)
        if ep % every == 0 or ep == episodes:
            ctx.log(episode=ep, env_step=ep * 50, success_rate=min(value, 1.0))
    return {"episodes": episodes, "env_steps": episodes * 50, "success_rate": min(value, 1.0)}


def flaky(ctx: RunContext) -> dict:
    if ctx.spec.seed == 1:
        raise RuntimeError("seed 1 always fails")
    return play(ctx, fetch.expert())


def crashy(ctx: RunContext) -> dict:
    env = fetch.make_env(ctx.spec.reward)
    for point in range(3):
        successes = 0
        for j in range(2):
            with ctx.rollout(j, episode=point, env_step=point * 50) as rec:
                successes += fetch.rollout(env, fetch.expert(), eval_seed(ctx.spec.seed, j), record=rec).success
        ctx.log(episode=point, env_step=point * 50, success_rate=successes / 2)
    with ctx.rollout(0, episode=3, env_step=150) as rec:
        for t in range(7):
            rec.scalar("reward", float(t))
            rec.next()
        raise RuntimeError("crashed in the middle of a recorded rollout")


@dataclass(frozen=True)
class ImagerConfig:
    frames: int = 20  # 84 x 336 random grey frames recorded after each evaluation point (28 KB each)


def imager(ctx: RunContext) -> dict:
    rng = np.random.default_rng(ctx.spec.seed)
    episodes = ctx.spec.episodes or 1
    for ep in range(1, episodes + 1):
        ctx.log(episode=ep, env_step=ep * 50, success_rate=0.5)
        with ctx.rollout(0, episode=ep, env_step=ep * 50) as rec:
            for _ in range(ctx.config.frames):
                rec.image("frame", rng.integers(0, 256, (84, 336), dtype=np.uint8))
                rec.next()
    return {"episodes": episodes, "env_steps": episodes * 50, "success_rate": 0.5}


COUNTER = Algorithm(
    name="counter",
    envs={"fetch-pick-place": ("sparse",)},
    config=CounterConfig,
    train=count,
    default_budget=10,
    default_eval_episodes=5,
    description="test-only: no simulator",
)
CRASHY = Algorithm(name="crashy", envs={"fetch-pick-place": ("sparse",)}, config=CounterConfig, train=crashy, default_budget=3)
IMAGER = Algorithm(name="imager", envs={"fetch-pick-place": ("sparse",)}, config=ImagerConfig, train=imager, default_budget=4)
FLAKY = Algorithm(name="flaky", envs={"fetch-pick-place": ("sparse", "dense")}, config=CounterConfig, train=flaky, default_budget=3)


@dataclass(frozen=True)
class FaultConfig(a3c.A3CConfig):
    fault: str = "raise"  # or "kill" (SIGKILL: no traceback, no message)
    fault_rank: int = 1
    fault_after: int = 30


class Fault(gym.Wrapper):
    def __init__(self, env: gym.Env, config: FaultConfig) -> None:
        super().__init__(env)
        self.config, self.steps = config, 0
        self.armed = multiprocessing.current_process().name == f"a3c-worker-{config.fault_rank}"

    def step(self, action):
        self.steps += 1
        if self.armed and self.steps > self.config.fault_after:
            if self.config.fault == "kill":
                os.kill(os.getpid(), signal.SIGKILL)
            raise RuntimeError("injected emulator fault")
        return self.env.step(action)


@dataclass
class FaultyProblem(a3c.Problem):
    def make_env(self):
        return Fault(super().make_env(), self.config)


FAULTY_A3C = Algorithm(
    name="a3c-faulty",
    envs={"mario-1-1": ("dense",)},
    config=FaultConfig,
    train=lambda ctx: a3c.train_with(ctx, FaultyProblem(ctx.spec.reward, ctx.config)),
    budget_units=("steps",),
    default_budget=100_000,
    default_eval_every=100_000,
    default_eval_episodes=1,
)
