"""Parts the end-to-end baseline's ablation factors are made of (`bc-e2e`'s config in reactive_bc.py).

Each factor tests one explanation of why end-to-end behaviour cloning fails on FetchPickAndPlace
here while the thesis reports 60%: the phase as an input, standardised inputs, an aggregated
dataset with minibatch updates instead of batch-1 online updates, and the per-phase diagnostics
that say where the learner fails. The factors that change who acts (expert data, DAgger, noise)
and the scripted gripper live in the trainer itself.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from harness.envs import fetch
from harness.envs.fetch import Phase

PHASES = tuple(Phase)  # approach, manipulate, retract, hold
PHASE_NAMES = tuple(p.name.lower() for p in PHASES)


def phase_one_hot(phase: Phase) -> np.ndarray:
    out = np.zeros(len(PHASES), dtype=np.float32)
    out[int(phase)] = 1.0
    return out


class Normaliser(nn.Module):
    """Running mean and standard deviation of the inputs seen in training (Welford's update), applied
    as (x - mean) / std; before two inputs are seen it passes them through. Its buffers are in the
    network's state_dict, so a checkpoint keeps them."""

    count: torch.Tensor
    mean: torch.Tensor
    m2: torch.Tensor

    def __init__(self, dim: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.eps = eps
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("m2", torch.zeros(dim, dtype=torch.float64))

    def observe(self, x: np.ndarray) -> None:
        v = torch.from_numpy(x.astype(np.float64))
        self.count += 1
        delta = v - self.mean
        self.mean += delta / self.count
        self.m2 += delta * (v - self.mean)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.count < 2:
            return x
        std = torch.sqrt(self.m2 / (self.count - 1)) + self.eps
        return ((x.double() - self.mean) / std).float()


class Replay:
    """Every labelled (input, target) pair of the run so far; uniform minibatches from a generator.

    Grows by doubling (a 20000-episode run holds one million pairs, about 130 MB)."""

    def __init__(self, in_dim: int, out_dim: int, capacity: int = 4096) -> None:
        self.x = np.empty((capacity, in_dim), dtype=np.float32)
        self.y = np.empty((capacity, out_dim), dtype=np.float32)
        self.n = 0

    def add(self, x: np.ndarray, y: np.ndarray) -> None:
        if self.n == len(self.x):
            self.x = np.concatenate([self.x, np.empty_like(self.x)])
            self.y = np.concatenate([self.y, np.empty_like(self.y)])
        self.x[self.n], self.y[self.n] = x, y
        self.n += 1

    def sample(self, rng: np.random.Generator, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        idx = rng.integers(0, self.n, size=min(batch, self.n))
        return torch.from_numpy(self.x[idx]), torch.from_numpy(self.y[idx])

    def state(self) -> dict[str, torch.Tensor]:
        return {"x": torch.from_numpy(self.x[: self.n].copy()), "y": torch.from_numpy(self.y[: self.n].copy())}

    @classmethod
    def from_state(cls, state: dict[str, torch.Tensor]) -> Replay:
        x, y = state["x"].numpy(), state["y"].numpy()
        out = cls(x.shape[1], y.shape[1], capacity=max(4096, len(x)))
        out.x[: len(x)], out.y[: len(y)], out.n = x, y, len(x)
        return out


class PhaseStats:
    """Training diagnostics since the last evaluation point: the share of labelled steps in each
    phase, and (learned gripper) how often the sign of the learner's gripper output agrees with the
    expert's label in each phase."""

    def __init__(self) -> None:
        self.steps = np.zeros(len(PHASES), dtype=np.int64)
        self.agree = np.zeros(len(PHASES), dtype=np.int64)

    def add(self, phase: Phase, out: np.ndarray, target: np.ndarray) -> None:
        self.steps[int(phase)] += 1
        if len(out) == fetch.ACTION_DIM:
            self.agree[int(phase)] += bool(np.sign(out[3]) == np.sign(target[3]))

    def figures(self, learned_gripper: bool) -> dict[str, float | None]:
        total = int(self.steps.sum())
        out: dict[str, float | None] = {}
        for i, name in enumerate(PHASE_NAMES):
            out[f"train_share_{name}"] = float(self.steps[i] / total) if total else None
        for i, name in enumerate(PHASE_NAMES):
            out[f"gripper_agree_{name}"] = float(self.agree[i] / self.steps[i]) if learned_gripper and self.steps[i] else None
        return out


def failed_phases(ended: list[tuple[bool, Phase]]) -> dict[str, float]:
    """The share of evaluation episodes that failed with the controller's phase tracker in each phase
    at the episode's last decision (they sum to 1 - success rate)."""
    failed = [p for ok, p in ended if not ok]
    return {f"failed_{name}": failed.count(phase) / len(ended) for name, phase in zip(PHASE_NAMES, PHASES, strict=True)}
