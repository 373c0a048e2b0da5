"""Fetch adapter: FetchPickAndPlace's env construction, policy input, phases and the scripted expert;
FetchReach and FetchPush (goal-conditioned tasks for `ddpg-her`'s cheap proof) beside it.

The phase detector and the scripted motions live here, in one implementation, because the expert,
the learned behaviours' labels and the reactive schedules' phase switching must agree exactly
(docs/design.md, "Fetch protocol (Fig. 12)"; after the thesis author's `approach/train.py`).
"""

from __future__ import annotations

import contextlib
import enum
import io
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from harness.envs import fetch_utils

FAMILY = "fetch-pick-place"
ENV_IDS = {"sparse": "FetchPickAndPlace-v4", "dense": "FetchPickAndPlaceDense-v4"}
# Every Fetch family: reward setting -> Gymnasium-Robotics env id (all 50-step goal envs, 4-d actions).
GOAL_ENV_IDS = {FAMILY: ENV_IDS, "fetch-reach": {"sparse": "FetchReach-v4"}, "fetch-push": {"sparse": "FetchPush-v4"}}
EPISODE_STEPS = 50
OBS_DIM = 28  # observation (25) + desired_goal (3)
OBJECT_OBS_DIM = 25  # `observation` of a Fetch env with a block (PickAndPlace, Push); FetchReach's has 10
ACTION_DIM = 4  # dx, dy, dz, gripper

# Thresholds (metres) and gain of the author's controller.
APPROACH_TOL = 0.015  # gripper within 1.5 cm of the point 3 cm above the block
GRASP_TOL = 0.005  # gripper within 5 mm of the block
PLACE_TOL = 0.01  # block within 1 cm of the goal
HOVER = 0.03  # approach target height above the block
GAIN = 6.0  # action = GAIN * position error (then clipped to [-1, 1])


class Phase(enum.IntEnum):
    APPROACH = 0
    MANIPULATE = 1
    RETRACT = 2
    HOLD = 3


# Scripted gripper command per phase: open while approaching, closed afterwards.
GRIPPER = {Phase.APPROACH: 0.05, Phase.MANIPULATE: -0.02, Phase.RETRACT: -0.01, Phase.HOLD: -0.01}


def _register() -> None:
    # gymnasium_robotics prints an unrelated Adroit notice on stderr at import; keep the CLI quiet.
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics
    gym.register_envs(gymnasium_robotics)


def make_env(reward: str) -> gym.Env:
    """The real Gymnasium-Robotics env for a reward setting (50-step episodes), its per-step code
    lean (`fetch_utils`: the same numbers bit for bit; about 0.1 ms a step beside the physics)."""
    _register()
    env = gym.make(ENV_IDS[reward], max_episode_steps=EPISODE_STEPS)
    fetch_utils.install(env)
    return env


def make_goal_env(family: str, reward: str) -> gym.Env:
    """A Fetch family's env (`GOAL_ENV_IDS`): FetchPickAndPlace as `make_env`; FetchReach and FetchPush
    as Gymnasium-Robotics ships them (the lean step expects pick-and-place's free gripper and object)."""
    if family == FAMILY:
        return make_env(reward)
    _register()
    return gym.make(GOAL_ENV_IDS[family][reward], max_episode_steps=EPISODE_STEPS)


def policy_input(obs: dict) -> np.ndarray:
    """The 28 values a policy sees: observation (25) followed by desired_goal (3)."""
    return np.concatenate([obs["observation"], obs["desired_goal"]]).astype(np.float32)


_HOVER_OFFSET = np.array([0.0, 0.0, HOVER])  # the approach target's offset from the block


def _block_rel(obs: dict) -> np.ndarray:
    return obs["observation"][6:9]  # block position minus gripper position


def _block_to_goal(obs: dict) -> np.ndarray:
    return obs["desired_goal"] - obs["observation"][3:6]


def _norm(v: np.ndarray) -> np.floating:
    """`np.linalg.norm` of a float vector, by the same `sqrt(v.dot(v))` it computes, without its checks
    (a quarter of the expert's time per step)."""
    return np.sqrt(v.dot(v))


def phase_done(phase: Phase, obs: dict) -> bool:
    """Whether the phase's exit condition holds in this observation."""
    if phase is Phase.APPROACH:
        return bool(_norm(_block_rel(obs) + _HOVER_OFFSET) < APPROACH_TOL)
    if phase is Phase.MANIPULATE:
        return bool(_norm(_block_rel(obs)) < GRASP_TOL)
    if phase is Phase.RETRACT:
        return bool(_norm(_block_to_goal(obs)) < PLACE_TOL)
    return False  # HOLD lasts until the episode ends


class PhaseTracker:
    """Monotone phase detector: a phase ends when its exit condition first holds, never to return.

    Several phases may end on one step, as in the author's chain of `while` loops.
    """

    def __init__(self) -> None:
        self.phase = Phase.APPROACH

    def reset(self) -> None:
        self.phase = Phase.APPROACH

    def update(self, obs: dict) -> Phase:
        while phase_done(self.phase, obs):
            self.phase = Phase(self.phase + 1)
        return self.phase


def scripted_motion(phase: Phase, obs: dict) -> np.ndarray:
    """The expert's (dx, dy, dz) for a phase, unclipped: GAIN times the phase's position error."""
    if phase is Phase.APPROACH:
        return GAIN * (_block_rel(obs) + _HOVER_OFFSET)
    if phase is Phase.MANIPULATE:
        return GAIN * _block_rel(obs)
    if phase is Phase.RETRACT:
        return GAIN * _block_to_goal(obs)
    return np.zeros(3)


def expert_label(phase: Phase, obs: dict) -> np.ndarray:
    """The expert's motion clipped to the action range: the imitation target."""
    return np.clip(scripted_motion(phase, obs), -1.0, 1.0).astype(np.float32)


class Controller(Protocol):
    """What a rollout drives: reset at the start of an episode, then one action per step."""

    def reset(self, obs: dict) -> None: ...

    def act(self, obs: dict) -> np.ndarray: ...


Motion = Callable[[dict], np.ndarray]  # obs -> (dx, dy, dz)


@dataclass
class PhasedController:
    """Phase switching and gripper scripted; the motion in each phase from `motions` or the expert."""

    motions: dict[Phase, Motion] = field(default_factory=dict)
    tracker: PhaseTracker = field(default_factory=PhaseTracker)

    def reset(self, obs: dict) -> None:
        self.tracker.reset()

    def act(self, obs: dict) -> np.ndarray:
        phase = self.tracker.update(obs)
        motion = self.motions.get(phase)
        xyz = motion(obs) if motion is not None else scripted_motion(phase, obs)
        action = np.empty(ACTION_DIM, dtype=np.float32)
        action[:3] = xyz
        action[3] = GRIPPER[phase]
        return np.clip(action, -1.0, 1.0, out=action)


def expert() -> PhasedController:
    """The thesis author's scripted pick-and-place controller."""
    return PhasedController()


@dataclass
class RandomController:
    """Uniform random actions from its own seeded generator."""

    rng: np.random.Generator

    def reset(self, obs: dict) -> None:
        pass

    def act(self, obs: dict) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, ACTION_DIM).astype(np.float32)


@dataclass(frozen=True)
class Episode:
    success: bool  # `is_success` at the last step
    steps: int
    ret: float  # sum of the env's reward under its setting


def rollout(env: gym.Env, controller: Controller, seed: int, record: Any = None) -> Episode:
    """Play one full episode from `env.reset(seed=seed)`; `record` (a `ctx.rollout(...)` recorder)
    gets every step: it only reads, so the episode is the same recorded or not."""
    obs, _ = env.reset(seed=seed)
    controller.reset(obs)
    recording = record is not None and record.active
    if recording:
        record_scene(env, record)
        # the phase detector the controllers use, run beside them, where there is a block (not FetchReach)
        tracker = PhaseTracker() if obs["observation"].shape[0] == OBJECT_OBS_DIM else None
    ret, steps, done = 0.0, 0, False
    info: dict[str, Any] = {}
    while not done:
        action = controller.act(obs)
        if recording:
            record_state(record, tracker.update(obs) if tracker else None, obs, action)
        obs, reward, terminated, truncated, info = env.step(action)
        ret += float(reward)
        steps += 1
        done = terminated or truncated
        if recording:
            record.scalar("reward", float(reward))
            record.next()
    success = bool(info.get("is_success", 0.0))
    if recording:
        record.outcome(**{"success": float(success), "return": ret})
    return Episode(success=success, steps=steps, ret=ret)


ACTION_NAMES = ("dx", "dy", "dz", "gripper")


def record_scene(env: gym.Env, record: Any) -> None:
    """The table (a box, from the model), logged once per run."""
    import mujoco
    import rerun as rr

    model, data = env.unwrapped.model, env.unwrapped.data  # type: ignore[attr-defined]  # a MujocoRobotEnv
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "table0")
    geom = int(np.flatnonzero(model.geom_bodyid == body)[0])
    box = rr.Boxes3D(centers=[data.geom_xpos[geom]], half_sizes=[model.geom_size[geom]], colors=[(150, 120, 90)], fill_mode="solid")
    record.static("world/table", box)


def record_state(record: Any, phase: Phase | None, obs: dict, action: np.ndarray) -> None:
    """One step as seen before acting: gripper, block, goal, the active behaviour and the action
    (no block and no behaviour where `phase` is None: FetchReach has no object)."""
    o = obs["observation"]
    record.point3d("gripper", o[0:3], radius=0.015)
    if phase is not None:
        record.point3d("block", o[3:6], radius=0.025)
    record.point3d("goal", obs["desired_goal"], radius=0.02, path=False)
    if phase is not None:
        record.state("behaviour", phase.name.lower())
    record.scalars("action", action, names=ACTION_NAMES)
