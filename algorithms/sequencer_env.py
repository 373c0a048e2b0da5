"""The temporal cortex's view of FetchPickAndPlace: frozen behaviours, and the env whose action picks one.

`SequencerEnv` turns one sequencer decision into the env steps of the chosen frozen behaviour
(algorithms/temporal_cortex.py trains the sequencer on it); the behaviours are a finished
bc-separate-freeze run's heads and feature extractor, loaded frozen.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import torch

from algorithms import bc_policy, reactive_bc
from harness.envs import fetch
from harness.envs.fetch import Phase
from harness.plugin import CHECKPOINT, NULL_ROLLOUT, InputError, load_checkpoint, train_seed

SOURCE = "bc-separate-freeze"  # the algorithm whose learned, frozen behaviours the cortex sequences
CHOICES = ("approach", "manipulate", "retract")  # action index -> behaviour
PHASES = tuple(bc_policy.BEHAVIOURS[c] for c in CHOICES)
HOLD = len(CHOICES)  # trace code of the scripted hold after the retract-exit event (events mode)
NAMES = (*CHOICES, "hold")
LETTERS = "AMRH"
EVENT_REWARDS = {  # events mode, per decision: (phase exit reached, not reached) for the first two, (success, failure) for the third
    "dense": ((1.0, -1.0), (1.0, -1.0), (1.0, -1.0)),
    "sparse": ((-1.0, -1.0), (-1.0, -1.0), (10.0, -1.0)),
}


# ---------------------------------------------------------------- frozen behaviours


def checkpoint_path(behaviours: str) -> Path:
    """A run folder names its checkpoint.pt."""
    path = Path(behaviours)
    return path / CHECKPOINT if path.is_dir() else path


def load_behaviours(path: Path, hidden: int) -> bc_policy.ReactiveNet:
    """The finished bc-separate-freeze network, checked, frozen and in eval mode."""
    ckpt = reactive_bc.load_stage_checkpoint(str(path))
    reactive_bc.check_checkpoint(SOURCE, reactive_bc.ReactiveConfig(hidden=hidden), ckpt, str(path))
    missing = [s for s in CHOICES if s not in ckpt["stages_done"]]
    if missing:
        raise InputError(f"checkpoint {path} of {SOURCE} has not learned {', '.join(missing)} yet")
    net = bc_policy.ReactiveNet(reactive_bc.head_sizes(reactive_bc.SCHEDULES[SOURCE]), hidden)
    net.load_state_dict(ckpt["model"])
    return net.requires_grad_(False).eval()


def weights_sha256(path: Path) -> str:
    """The behaviours' weights, hashed by name and value: the same for the same weights, whatever
    file they were saved to (torch.save's bytes carry the file's name)."""
    digest = hashlib.sha256()
    for name, tensor in sorted(load_checkpoint(path)["model"].items()):
        digest.update(name.encode())
        digest.update(tensor.contiguous().numpy().tobytes())
    return digest.hexdigest()


# ---------------------------------------------------------------- the sequencer's env


class SequencerEnv:
    """FetchPickAndPlace as the sequencer sees it: action i fires behaviour CHOICES[i] until the next
    decision (`decide`: the next scripted phase-exit event, or `decide_every` env steps); the
    observation is the behaviours' frozen features of the policy input and the previous choice (one-hot).

    Training resets follow the A3C worker: its first `reset(seed=rank)` starts that worker's stream of
    training episodes, train_seed(run seed, rank + workers * k), disjoint from the evaluation seeds.
    `trace` is the behaviour run at every env step of the current episode (HOLD for the scripted
    hold), `phases` what the scripted phase detector says at those steps.
    """

    def __init__(
        self, reward: str, net: bc_policy.ReactiveNet, decide_every: int, run_seed: int, workers: int, decide: str = "events"
    ) -> None:
        self.env = fetch.make_env(reward)
        self.reward = reward
        self.net, self.decide_every, self.decide = net, decide_every, decide
        self.run_seed, self.workers = run_seed, workers
        self.stream, self.k = 0, 0
        self.tracker = fetch.PhaseTracker()
        self.trace: list[int] = []
        self.phases: list[int] = []
        self.obs: dict = {}
        self.info: dict = {}
        self.prev = -1
        self.decision = 0  # decisions made in this episode
        self.over = False  # the env's episode has ended (events mode may still owe decisions)
        self.ret = 0.0  # the env's reward summed over the current episode
        self.record: Any = NULL_ROLLOUT  # the recorder of the episode in progress (evaluation only)

    @property
    def obs_dim(self) -> int:
        last: torch.nn.Linear = self.net.features[-2]  # type: ignore[assignment]
        return last.out_features + len(CHOICES)

    def _view(self) -> np.ndarray:
        with torch.inference_mode():
            features = self.net.features(torch.from_numpy(fetch.policy_input(self.obs))).numpy()
        onehot = np.zeros(len(CHOICES), dtype=np.float32)
        if self.prev >= 0:
            onehot[self.prev] = 1.0
        return np.concatenate([features, onehot]).astype(np.float32)

    def begin(self, seed: int, record: Any = NULL_ROLLOUT) -> tuple[np.ndarray, dict]:
        """Start an episode from `env.reset(seed=seed)`; `record` (a ctx.rollout recorder) gets its steps."""
        self.obs, info = self.env.reset(seed=seed)
        self.record = record
        if record.active:
            fetch.record_scene(self.env, record)
        self.tracker.reset()
        self.trace, self.phases, self.prev, self.ret = [], [], -1, 0.0
        self.decision, self.over, self.info = 0, False, {}
        return self._view(), info

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        if seed is not None:  # the worker's rank
            self.stream, self.k = seed, 0
        episode = self.stream + self.workers * self.k
        self.k += 1
        return self.begin(train_seed(self.run_seed, episode))

    def motion(self, choice: int, obs: dict) -> np.ndarray:
        """The env action of behaviour `choice` in this state: its frozen head's (x, y, z) and its gripper
        command; HOLD: no motion, gripper closed (the author's scripted hold)."""
        if choice == HOLD:
            return bc_policy.to_action(Phase.HOLD, np.zeros(3, dtype=np.float32), e2e=False)
        with torch.inference_mode():
            xyz = self.net(torch.from_numpy(fetch.policy_input(obs)), CHOICES[choice]).numpy()
        return bc_policy.to_action(PHASES[choice], xyz, e2e=False)

    def _env_step(self, choice: int) -> float:
        """One env step with behaviour `choice`; the env's reward."""
        self.trace.append(choice)
        self.phases.append(int(self.tracker.update(self.obs)))
        action = self.motion(choice, self.obs)
        if self.record.active:  # the chosen behaviour is the active one; the scripted switching's beside it
            fetch.record_state(self.record, PHASES[choice] if choice < HOLD else Phase.HOLD, self.obs, action)
            self.record.state("scripted_phase", Phase(self.phases[-1]).name.lower())
            self.record.scalar("decision", self.decision)
        self.obs, reward, terminated, truncated, self.info = self.env.step(action)
        self.ret += float(reward)
        self.over = bool(terminated or truncated)
        if self.record.active:
            self.record.scalar("reward", float(reward))
            self.record.next()
        return float(reward)

    def step(self, choice: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        reward, done = self._step_events(choice) if self.decide == "events" else self._step_every(choice)
        self.prev = choice
        self.decision += 1
        return self._view(), reward, done, False, self.info

    def _step_every(self, choice: int) -> tuple[float, bool]:
        total, n = 0.0, 0
        while n < self.decide_every and not self.over:
            total, n = total + self._env_step(choice), n + 1
        return total / n, self.over

    def _step_events(self, choice: int) -> tuple[float, bool]:
        """Decision k covers scripted phase k: `choice` runs until that phase's exit condition holds or
        the episode ends; the third also runs the scripted hold to the end. The author's reward."""
        phase = PHASES[self.decision]
        started = not self.over
        while not self.over and not fetch.phase_done(phase, self.obs):
            self._env_step(choice)
        reached = started and fetch.phase_done(phase, self.obs)
        last = self.decision == len(CHOICES) - 1
        if last:
            while not self.over:
                self._env_step(HOLD)
            reached = bool(self.info.get("is_success", 0.0))
        hit, miss = EVENT_REWARDS[self.reward][self.decision]
        return (hit if reached else miss), last

    def close(self) -> None:
        self.env.close()


def agreement(trace: list[int], phases: list[int]) -> float:
    """Share of steps where the behaviour run is the one the hand-coded switching would fire (a
    retract choice in its final hold phase counts as agreeing: the retract head holds the block at the goal)."""
    ran = [PHASES[c] if c < HOLD else Phase.HOLD for c in trace]
    return float(np.mean([r == p or (r == Phase.RETRACT and p == Phase.HOLD) for r, p in zip(ran, phases, strict=True)])) if trace else 0.0


def run_length(trace: list[int]) -> str:
    """A compact sequence: 'A12 M5 R13 H20' (letter of the behaviour or H for the scripted hold, consecutive env steps)."""
    out: list[str] = []
    for choice in trace:
        if out and out[-1][0] == LETTERS[choice]:
            out[-1] = f"{LETTERS[choice]}{int(out[-1][1:]) + 1}"
        else:
            out.append(f"{LETTERS[choice]}1")
    return " ".join(out)
