"""Super Mario Bros 1-1 adapter: the real NES emulator (gymnasium-mariobros), preprocessing and the
three reward settings of the thesis's first experiment (docs/design.md, "Mario protocol (Fig. 11)";
thesis 3.1.3, 3.2.1).

One episode is one life: the single-stage env ends when Mario dies or reaches the flag. Every setting
puts the same progress figures in `info`, so runs under different rewards are read on one scale:

    progress = clip((x_pos - START_X) / (END_X - START_X), 0, 1), and 1 once the flag is reached,

with START_X = 40 (Mario's x at reset) and END_X = 3266 (the end of 1-1, as in the ICM paper).
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from harness.envs import mario_ram, mario_start

FAMILY = "mario-1-1"
REWARDS = ("dense", "sparse", "none")
ENV_ID = mario_start.ENV_ID
START_X, END_X = 40, 3266
N_ACTIONS = 7  # gymnasium_mariobros.actions.SIMPLE_MOVEMENT
DENSE_CLIP = 15.0  # the emulator env's own reward range is (-15, 15); a death pays -25 unclipped
MILESTONES = 10  # sparse: +1 each time the episode's best progress passes another tenth of the level


@dataclass(frozen=True)
class Preprocess:
    """How frames reach the agent (thesis 3.1.3: 84x84 grey, 4 frames stacked; frame skip 4)."""

    frame_skip: int = 4
    frame_stack: int = 4
    size: int = 84
    # Harness choice, not the thesis's: end an episode after this many agent steps without a new
    # best x position (the game's own clock would let a stuck agent stand ~2400 steps at a pipe).
    stall_steps: int = 400


def progress(x_pos: int, flag: bool = False) -> float:
    """Fraction of level 1-1 covered at horizontal position `x_pos`."""
    if flag:
        return 1.0
    return float(np.clip((x_pos - START_X) / (END_X - START_X), 0.0, 1.0))


class Progress(gym.Wrapper):
    """Puts `progress`, `progress_max`, `flag` and the raw emulator reward in `info`, and truncates
    an episode that stalls. Sits under the reward settings so each of them reads the same figures."""

    def __init__(self, env: gym.Env, stall_steps: int) -> None:
        super().__init__(env)
        self.stall_steps = stall_steps
        self.best_x = START_X
        self.best = 0.0
        self.since_best = 0

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        obs, info = self.env.reset(**kwargs)
        self.best_x, self.best, self.since_best = info["x_pos"], 0.0, 0
        return obs, self._info(info, 0.0)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.since_best += 1
        if info["x_pos"] > self.best_x or info["flag_get"]:
            self.best_x, self.since_best = max(self.best_x, info["x_pos"]), 0
        if self.stall_steps and self.since_best >= self.stall_steps and not terminated:
            truncated = True
        return obs, reward, terminated, truncated, self._info(info, float(reward))

    def _info(self, info: dict, emulator_reward: float) -> dict:
        now = progress(info["x_pos"], info["flag_get"])
        self.best = max(self.best, now)
        return {
            **info,
            "progress": now,
            "progress_max": self.best,
            "flag": bool(info["flag_get"]),
            "x_max": int(self.best_x),
            "emulator_reward": emulator_reward,
        }


class DenseReward(gym.RewardWrapper):
    """dense: the emulator's per-step reward (x movement, clock tick, death), clipped to
    [-15, 15] and scaled to [-1, 1]."""

    def reward(self, reward: SupportsFloat) -> float:
        return float(np.clip(float(reward), -DENSE_CLIP, DENSE_CLIP)) / DENSE_CLIP


class SparseReward(gym.Wrapper):
    """sparse: +1 each time the episode's best progress passes another 10% of the level (two
    tenths passed in one step pay 2), nothing otherwise (thesis 3.2.1)."""

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        obs, info = self.env.reset(**kwargs)
        self.paid = 0
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict]:
        obs, _, terminated, truncated, info = self.env.step(action)
        reached = int(np.floor(info["progress_max"] * MILESTONES + 1e-9))
        reward, self.paid = float(reached - self.paid), max(self.paid, reached)
        return obs, reward, terminated, truncated, info


class NoReward(gym.RewardWrapper):
    """none: no extrinsic reward at all (curiosity alone)."""

    def reward(self, reward: SupportsFloat) -> float:
        return 0.0


GREY_WEIGHTS = np.array([0.2125, 0.7154, 0.0721])  # gymnasium's GrayscaleObservation: sum of weighted channels, truncated


def grey_exact(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 -> (...) uint8 exactly as gymnasium's GrayscaleObservation computes it (float64)."""
    return np.sum(np.multiply(rgb, GREY_WEIGHTS), axis=-1).astype(np.uint8)


@functools.cache
def grey_table() -> np.ndarray:
    """grey_exact of every 24-bit colour, indexed by (r << 16) | (g << 8) | b (16 MiB, built once a process).

    Each entry is computed by `grey_exact` itself, a block of colours at a time, so a lookup gives
    the stock wrapper's value bit for bit, at a fifth of its time per frame (results/BENCH.md)."""
    table = np.empty(1 << 24, dtype=np.uint8)
    block = np.arange(1 << 20, dtype=np.uint32)
    rgb = np.empty((1 << 20, 3), dtype=np.uint8)
    for start in range(0, 1 << 24, 1 << 20):
        colour = block + start
        rgb[:, 0], rgb[:, 1], rgb[:, 2] = colour >> 16, (colour >> 8) & 0xFF, colour & 0xFF
        table[start : start + (1 << 20)] = grey_exact(rgb)
    return table


class Grey(gym.ObservationWrapper):
    """RGB (H, W, 3) -> grey (H, W) uint8: gymnasium's GrayscaleObservation, through `grey_table`."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        h, w, _ = env.observation_space.shape  # type: ignore[misc]
        self.observation_space = gym.spaces.Box(0, 255, (h, w), np.uint8)
        self.table = grey_table()

    def observation(self, observation: np.ndarray) -> np.ndarray:
        r, g, b = (observation[..., i].astype(np.uint32) for i in range(3))
        return self.table[(r << 16) | (g << 8) | b]


REWARD_WRAPPERS: dict[str, type[gym.Wrapper]] = {"dense": DenseReward, "sparse": SparseReward, "none": NoReward}


def make_env(reward: str, pre: Preprocess = Preprocess()) -> gym.Env:
    """The real emulator under one reward setting; observations are (frame_stack, size, size) uint8.

    Order: buttons -> frame skip (max of the last two frames) -> progress -> reward setting ->
    grey -> resize -> stack -> episode statistics. The unwrapped env's `screen` is the RGB frame.
    """
    if reward not in REWARD_WRAPPERS:
        raise ValueError(f"{FAMILY} has no reward setting {reward!r} (it has {', '.join(REWARDS)})")
    import gymnasium_mariobros  # noqa: F401  (registers the ids)
    from gymnasium_mariobros.actions import SIMPLE_MOVEMENT
    from gymnasium_mariobros.wrappers import JoypadSpace

    with warnings.catch_warnings():  # "out of date": the package registers v1-v3 for other ROM modes
        warnings.simplefilter("ignore")
        env = gym.make(ENV_ID, disable_env_checker=True, max_episode_steps=None)
    mario_ram.install(env)  # RAM read where it is read, not copied after every frame: same values
    mario_start.install(env)  # every instance resets to the same emulator state (mario_start.py)
    env = JoypadSpace(env, SIMPLE_MOVEMENT)
    if pre.frame_skip > 1:
        env = gym.wrappers.MaxAndSkipObservation(env, skip=pre.frame_skip)
    env = Progress(env, pre.stall_steps)
    env = REWARD_WRAPPERS[reward](env)
    env = Grey(env)
    env = gym.wrappers.ResizeObservation(env, (pre.size, pre.size))
    env = gym.wrappers.FrameStackObservation(env, pre.frame_stack)
    return gym.wrappers.RecordEpisodeStatistics(env)


def screen(env: gym.Env) -> np.ndarray:
    """The emulator's current RGB screen (240x256x3), for recordings."""
    return env.unwrapped.screen  # type: ignore[attr-defined]  # gymnasium-mariobros' env


@dataclass
class Episode:
    """One finished episode, with the figures every Mario run reports."""

    steps: int
    ret: float  # extrinsic return under the run's reward setting
    progress: float  # best progress reached in the episode (0..1)
    flag: bool
    x_max: int


def finished(info: dict, steps: int, ret: float) -> Episode:
    return Episode(steps=steps, ret=ret, progress=info["progress_max"], flag=bool(info["flag"]), x_max=int(info["x_max"]))


def summarise(episodes: list[Episode]) -> dict[str, float]:
    """The Mario figures of summary.json and metrics.csv (docs/design.md, "The results store")."""
    prog = np.array([e.progress for e in episodes])
    return {
        "progress_mean": float(prog.mean()),
        "progress_max": float(prog.max()),
        "flag_rate": float(np.mean([e.flag for e in episodes])),
        "return_ext": float(np.mean([e.ret for e in episodes])),
    }
