"""Gymnasium's CartPole-v1, MountainCar-v0 and FrozenLake-v1: cheap real env families on which the A3C
plugins show in minutes that they learn (experiment fig11-lite; docs/design.md, "Small-env protocol
(fig11-lite)"), and where curiosity has a positive control (experiment curiosity-control).

- `cartpole`: reward `dense`, the env's own (+1 per step the pole stays up); an episode ends when the
  pole falls (terminated) or after 500 steps (truncated). Figures: `return_mean` and `progress_mean`
  (return / 500).
- `mountain-car`: reward `sparse` (+1 on the step the car reaches the flag, else 0) or `none` (0
  always); an episode ends at the flag (terminated) or after 200 steps (truncated). Figure:
  `success_rate`, the fraction of episodes that reached the flag. Observations are scaled from the
  env's bounds to [-1, 1] (harness choice: the raw velocity spans only +-0.07).
- `frozen-lake`: FrozenLake-v1 on a 12 x 12 map of ice only (start top left, goal bottom right, no
  holes), `is_slippery=False`, 22 steps, exactly the shortest path: only 22 right-or-down moves in some
  order reach the goal (a uniformly random policy: C(22, 11) / 4^22 = 4e-8 an episode). Reward `sparse`
  (the env's own +1 at the goal) or `none`; observation the one-hot cell (144). Figure: `success_rate`.
  The control Ray RLlib's curiosity example uses (rllib/examples/curiosity/).

Every episode's `info` carries `success` (CartPole: it lasted all 500 steps; MountainCar: the flag).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

CARTPOLE, MOUNTAIN_CAR, FROZEN_LAKE = "cartpole", "mountain-car", "frozen-lake"
LAKE_SIZE = 12  # the map's side
LAKE_STEPS = 2 * (LAKE_SIZE - 1)  # the time limit: the shortest path from start to goal
LAKE_MAP = ["S" + "F" * (LAKE_SIZE - 1)] + ["F" * LAKE_SIZE] * (LAKE_SIZE - 2) + ["F" * (LAKE_SIZE - 1) + "G"]


@dataclass(frozen=True)
class Spec:
    """One family: its Gymnasium id, reward settings, observation and action sizes, episode limit."""

    env_id: str
    rewards: tuple[str, ...]  # the first is the default
    obs_dim: int  # the observation vector's length
    n_actions: int
    max_steps: int  # the env's own truncation
    scaled: bool  # observations scaled from the env's bounds to [-1, 1]


SPECS = {
    CARTPOLE: Spec("CartPole-v1", ("dense",), obs_dim=4, n_actions=2, max_steps=500, scaled=False),
    MOUNTAIN_CAR: Spec("MountainCar-v0", ("sparse", "none"), obs_dim=2, n_actions=3, max_steps=200, scaled=True),
    FROZEN_LAKE: Spec("FrozenLake-v1", ("sparse", "none"), obs_dim=LAKE_SIZE**2, n_actions=4, max_steps=LAKE_STEPS, scaled=False),
}


class Outcome(gym.Wrapper):
    """Puts `success` in `info`: reached the flag (a termination) for MountainCar, lasted to the
    truncation without falling for CartPole."""

    def __init__(self, env: gym.Env, success_is_termination: bool) -> None:
        super().__init__(env)
        self.success_is_termination = success_is_termination

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        success = terminated if self.success_is_termination else truncated and not terminated
        return obs, reward, terminated, truncated, {**info, "success": bool(success)}


class FlagReward(gym.Wrapper):
    """MountainCar `sparse`: +1 on the step that reaches the flag, 0 otherwise; `none`: 0 always."""

    def __init__(self, env: gym.Env, pay: bool) -> None:
        super().__init__(env)
        self.pay = pay

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict]:
        obs, _, terminated, truncated, info = self.env.step(action)
        return obs, float(self.pay and terminated), terminated, truncated, info


class OneHot(gym.ObservationWrapper):
    """A discrete cell as its one-hot float32 vector."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = env.observation_space
        assert isinstance(space, gym.spaces.Discrete)
        self.n = int(space.n)
        self.observation_space = gym.spaces.Box(0.0, 1.0, (self.n,), np.float32)

    def observation(self, observation: Any) -> np.ndarray:
        out = np.zeros(self.n, np.float32)
        out[int(observation)] = 1.0
        return out


class Scaled(gym.ObservationWrapper):
    """Observations mapped from the env's bounds to [-1, 1], as float32."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = env.observation_space
        assert isinstance(space, gym.spaces.Box)
        self.mid = ((space.high + space.low) / 2).astype(np.float32)
        self.half = ((space.high - space.low) / 2).astype(np.float32)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, space.shape, np.float32)

    def observation(self, observation: Any) -> np.ndarray:
        return ((np.asarray(observation, np.float32) - self.mid) / self.half).astype(np.float32)


def make_env(family: str, reward: str) -> gym.Env:
    """The family's Gymnasium env under one reward setting, with `success` in every step's info."""
    spec = SPECS[family]
    if reward not in spec.rewards:
        raise ValueError(f"{family} has no reward setting {reward!r} (it has {', '.join(spec.rewards)})")
    env: gym.Env
    if family == FROZEN_LAKE:
        env = OneHot(gym.make(spec.env_id, desc=LAKE_MAP, is_slippery=False, max_episode_steps=spec.max_steps))
    else:
        env = gym.make(spec.env_id)
    # MountainCar and FrozenLake end (terminate) only at their goal: there are no holes on this lake
    env = Outcome(env, success_is_termination=family in (MOUNTAIN_CAR, FROZEN_LAKE))
    if family in (MOUNTAIN_CAR, FROZEN_LAKE):
        env = FlagReward(env, pay=reward == "sparse")
    return Scaled(env) if spec.scaled else env


@dataclass
class Episode:
    """One finished episode, with the figures every run on these families reports."""

    steps: int
    ret: float  # return under the run's reward setting
    success: bool


def finished(info: dict, steps: int, ret: float) -> Episode:
    return Episode(steps=steps, ret=ret, success=bool(info.get("success", False)))


def summarise(family: str, episodes: list[Episode]) -> dict[str, float]:
    """The family's figures over evaluation episodes (docs/design.md, "The results store")."""
    returns = np.array([e.ret for e in episodes], dtype=float)
    figures = {"return_mean": float(returns.mean())}
    if family == CARTPOLE:
        figures["progress_mean"] = float(returns.mean() / SPECS[CARTPOLE].max_steps)
    else:
        figures["success_rate"] = float(np.mean([e.success for e in episodes]))
    figures["steps_mean"] = float(np.mean([e.steps for e in episodes]))
    return figures
