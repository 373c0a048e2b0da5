"""The behaviour-cloning network and the controller it drives (thesis 3.3.2), for every `bc-*` schedule.

One feature extractor with a linear head per behaviour (or one e2e head); the phase switching and,
for the reactive behaviours, the gripper stay scripted. Training lives in reactive_bc.py.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from algorithms import e2e_parts
from harness.envs import fetch
from harness.envs.fetch import Phase
from harness.plugin import NULL_ROLLOUT, eval_seed

Recorder = Callable[[int], Any]  # evaluation episode index -> its recorder (ctx.rollout)

BEHAVIOURS = {"approach": Phase.APPROACH, "manipulate": Phase.MANIPULATE, "retract": Phase.RETRACT}
E2E = "e2e"


class ReactiveNet(nn.Module):
    """28 -> hidden -> hidden (ELU) feature extractor with one linear head per behaviour (thesis 3.3.2).

    Two of bc-e2e's ablation factors change its input: `phase_input` appends the tracker's phase
    (one-hot, 4 more inputs) and `normalise` standardises the inputs by running statistics."""

    def __init__(self, heads: dict[str, int], hidden: int = 128, phase_input: bool = False, normalise: bool = False) -> None:
        super().__init__()
        self.phase_input = phase_input
        self.in_dim = in_dim = fetch.OBS_DIM + (len(e2e_parts.PHASES) if phase_input else 0)
        self.features = nn.Sequential(nn.Linear(in_dim, hidden), nn.ELU(), nn.Linear(hidden, hidden), nn.ELU())
        self.heads = nn.ModuleDict({name: nn.Linear(hidden, n) for name, n in heads.items()})
        self.norm = e2e_parts.Normaliser(in_dim) if normalise else None

    def raw_input(self, obs: dict, phase: Phase) -> np.ndarray:
        """The input before standardising: the 28 values, and the phase one-hot with `phase_input`."""
        x = fetch.policy_input(obs)
        return np.concatenate([x, e2e_parts.phase_one_hot(phase)]) if self.phase_input else x

    def standardise(self, x: torch.Tensor) -> torch.Tensor:
        return x if self.norm is None else self.norm(x)

    def forward(self, x: torch.Tensor, head: str) -> torch.Tensor:
        # The layers' own ops, called directly: the same maths as self.heads[head](self.features(x)),
        # without nn.Module's per-call overhead (~90 us of a ~0.8 ms update on this CPU).
        first: nn.Linear = self.features[0]  # type: ignore[assignment]
        second: nn.Linear = self.features[2]  # type: ignore[assignment]
        out: nn.Linear = self.heads[head]  # type: ignore[assignment]
        h = F.elu(F.linear(x, first.weight, first.bias))
        h = F.elu(F.linear(h, second.weight, second.bias))
        return F.linear(h, out.weight, out.bias)


def head_width(net: ReactiveNet, head: str = E2E) -> int:
    out: nn.Linear = net.heads[head]  # type: ignore[assignment]
    return out.out_features


def label(stage: str, phase: Phase, obs: dict) -> np.ndarray:
    """The expert's action for this state, clipped to the action range: xyz, plus the gripper for e2e."""
    xyz = fetch.expert_label(phase, obs)
    return np.append(xyz, np.float32(fetch.GRIPPER[phase])) if stage == E2E else xyz


def learns(stage: str, phase: Phase) -> bool:
    """Whether the learner acts and is labelled in `phase` during `stage`."""
    return stage == E2E or BEHAVIOURS.get(stage) == phase


# ---------------------------------------------------------------- acting


def to_action(phase: Phase, out: np.ndarray, e2e: bool) -> np.ndarray:
    """The env action, clipped: the network's four outputs (e2e), or a motion with the scripted gripper."""
    if e2e:
        return np.clip(out, -1.0, 1.0).astype(np.float32)
    action = np.empty(fetch.ACTION_DIM, dtype=np.float32)
    action[:3] = out
    action[3] = fetch.GRIPPER[phase]
    return np.clip(action, -1.0, 1.0, out=action)


class LearnedController:
    """Scripted phase switching and gripper; the given learned heads move the gripper in their phases.

    With the e2e head, the network's four outputs are the whole action in every phase.
    """

    def __init__(self, net: ReactiveNet, heads: tuple[str, ...]) -> None:
        self.net = net
        self.heads = {BEHAVIOURS[h]: h for h in heads if h != E2E}
        self.e2e = E2E in heads
        # bc-e2e with the scripted gripper has three outputs: the gripper comes from the phase, as for the others
        self.whole_action = self.e2e and head_width(net) == fetch.ACTION_DIM
        self.tracker = fetch.PhaseTracker()

    def reset(self, obs: dict) -> None:
        self.tracker.reset()

    def act(self, obs: dict) -> np.ndarray:
        return self.action(self.tracker.update(obs), obs)

    def action(self, phase: Phase, obs: dict) -> np.ndarray:
        """The action in `phase` (already detected by the caller's tracker)."""
        if not (self.e2e or phase in self.heads):
            return to_action(phase, fetch.scripted_motion(phase, obs), e2e=False)
        with torch.inference_mode():
            x = self.net.standardise(torch.from_numpy(self.net.raw_input(obs, phase)))
            out = self.net(x, E2E if self.e2e else self.heads[phase]).numpy()
        return to_action(phase, out, self.whole_action)


def evaluate(
    env: Any,
    net: ReactiveNet,
    heads: tuple[str, ...],
    seed: int,
    episodes: int,
    record: Recorder | None = None,
    ended: list[tuple[bool, Phase]] | None = None,
) -> float:
    """Success rate of the controller with `heads` learned, on the run's evaluation seeds.

    `record(j)` gives the recorder for evaluation episode j (ctx.rollout): the recorded rollouts are
    these same evaluation episodes, so recording adds no episode and draws from no RNG. `ended`, if
    given, gets each episode's (success, the tracker's phase at its last decision).
    """
    controller = LearnedController(net, heads)
    successes = 0
    for j in range(episodes):
        with record(j) if record is not None else NULL_ROLLOUT as rec:
            won = fetch.rollout(env, controller, eval_seed(seed, j), record=rec).success
        successes += won
        if ended is not None:
            ended.append((won, controller.tracker.phase))
    return successes / episodes
