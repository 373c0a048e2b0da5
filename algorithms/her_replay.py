"""HER's replay for `ddpg-her` (algorithms/ddpg_her.py): whole episodes with every batch's goals drawn at
once, and the running input statistics, as openai/baselines' `her/replay_buffer.py`, `her/her_sampler.py`
and `her/normalizer.py` do them (one process: no MPI averaging, no locks)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


class Normaliser:
    """baselines' `Normalizer`: running sums, the count starting at 1, std at least `eps`, output clipped."""

    def __init__(self, size: int, eps: float, clip: float) -> None:
        self.eps, self.clip = eps, clip
        self.sum, self.sumsq, self.count = np.zeros(size), np.zeros(size), 1.0
        self.mean, self.std = np.zeros(size, np.float32), np.ones(size, np.float32)

    def update(self, v: np.ndarray) -> None:
        """Add the rows of `v` (n, size) and recompute mean and std (baselines: update, recompute_stats)."""
        self.sum += v.sum(axis=0, dtype=np.float64)
        self.sumsq += np.square(v, dtype=np.float64).sum(axis=0)
        self.count += len(v)
        self._recompute()

    def _recompute(self) -> None:
        mean = self.sum / self.count
        self.mean = mean.astype(np.float32)
        self.std = np.sqrt(np.maximum(self.eps**2, self.sumsq / self.count - mean**2)).astype(np.float32)

    def __call__(self, v: np.ndarray) -> np.ndarray:
        return np.clip((v - self.mean) / self.std, -self.clip, self.clip)

    def state(self) -> dict[str, Any]:
        return {"sum": torch.from_numpy(self.sum.copy()), "sumsq": torch.from_numpy(self.sumsq.copy()), "count": self.count}

    def load(self, state: dict[str, Any]) -> None:
        self.sum, self.sumsq, self.count = state["sum"].numpy().copy(), state["sumsq"].numpy().copy(), float(state["count"])
        self._recompute()


class EpisodeBuffer:
    """Whole episodes (baselines' `ReplayBuffer`), with HER's goals drawn for a whole batch at once.

    Per stored episode: o and ag at T + 1 instants, g and u at T. When full, a new episode replaces a
    uniformly random one (baselines' `_get_storage_idx`)."""

    KEYS = ("o", "ag", "g", "u")

    def __init__(self, episodes: int, dim_o: int, dim_g: int, dim_u: int, steps: int) -> None:
        self.steps, self.size, self.n = steps, episodes, 0
        self.o = np.zeros((episodes, steps + 1, dim_o), np.float32)
        self.ag = np.zeros((episodes, steps + 1, dim_g), np.float32)
        self.g = np.zeros((episodes, steps, dim_g), np.float32)
        self.u = np.zeros((episodes, steps, dim_u), np.float32)

    def store(self, episode: dict[str, np.ndarray], rng: np.random.Generator) -> None:
        i = self.n if self.n < self.size else int(rng.integers(0, self.size))
        for k in self.KEYS:
            getattr(self, k)[i] = episode[k]
        self.n = min(self.n + 1, self.size)

    def sample(self, rng: np.random.Generator, n: int, future_p: float, strategy: str) -> dict[str, np.ndarray]:
        """`n` transitions (baselines' `_sample_her_transitions`): episode and time uniform, the goal
        replaced with probability `future_p` by the achieved goal of instant t' in [t + 1, T] ("future"),
        T ("final") or [1, T] ("episode")."""
        T = self.steps
        ep = rng.integers(0, self.n, n)
        t = rng.integers(T, size=n)
        g = self.g[ep, t]
        her = rng.uniform(size=n) < future_p
        offset = (rng.uniform(size=n) * (T - t)).astype(np.int64)
        if strategy == "future":
            later = t + 1 + offset
        elif strategy == "final":
            later = np.full(n, T)
        else:  # episode
            later = 1 + (rng.uniform(size=n) * T).astype(np.int64)
        g[her] = self.ag[ep[her], later[her]]
        return {"o": self.o[ep, t], "o2": self.o[ep, t + 1], "ag": self.ag[ep, t], "ag2": self.ag[ep, t + 1], "g": g, "u": self.u[ep, t]}

    def state(self) -> dict[str, Any]:
        return {k: torch.from_numpy(getattr(self, k)[: self.n].copy()) for k in self.KEYS} | {"n": self.n}

    def load(self, state: dict[str, Any]) -> None:
        self.n = int(state["n"])
        for k in self.KEYS:
            getattr(self, k)[: self.n] = state[k].numpy()
