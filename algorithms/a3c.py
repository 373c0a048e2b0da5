"""A3C (Mnih et al. 2016) as thesis 3.1 builds it, on Super Mario Bros 1-1 (and CartPole, MountainCar); plugin `a3c`.

Hogwild training (algorithms/hogwild.py): `workers` spawned processes each play their own emulator
with a local copy of the shared network and every `n_steps` push the gradient of their n-step
actor-critic loss into the shared parameters through one shared Adam. The run's own process
evaluates a copy of the weights each time the shared step counter passes a multiple of
`eval_every`, for `eval_episodes` episodes, while training goes on.

With `workers=1` a run is deterministic (same spec and seed, same numbers); with more it is not,
as Hogwild's interleaving of updates depends on the OS scheduler.

This module is the Mario problem (`Problem`: the emulator, the conv-LSTM `ActorCritic`, the Mario
figures and recordings), the small envs' problem (`ClassicProblem`: the same network with an MLP
encoder for their state vectors; `encoder` picks it from the observation's shape) and the run
(`train_with`), which algorithms/icm.py reuses with its bonus.

On the small envs the plugin has defaults of its own (`CLASSIC`, in each run's config and id): Mario's
are tuned for 10M frames of a slow emulator with rewards scaled to [-1, 1], these for 100k steps of a
simulator that pays +1 a step for up to 500 steps: lr 1e-3 (few updates to spend); n_steps 20 (five
times as many updates, as in Pathak et al.'s A3C); gamma 0.98 (a horizon of ~50 steps: enough to see
a pole falling, with values up to 50 instead of 100); GAE lambda 0.95 and value weight 0.25 (lower
variance advantages and a value loss that does not swamp the shared LSTM: one-worker runs with
lambda 1 and weight 0.5 swung between 20 and 500 from one evaluation to the next); entropy weight
0.05 (advantages of +-10 dwarf 0.01's bonus: the policy collapsed onto one action mid-run).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from algorithms import hogwild, hogwild_state
from harness.envs import FAMILIES, classic, mario
from harness.plugin import CHECKPOINT, Algorithm, InputError, RunContext, eval_seed, save_checkpoint, train_seed


@dataclass(frozen=True)
class A3CConfig(hogwild.ActorCriticConfig):
    """The actor-critic's settings (workers, lr, gamma, gae_lambda, entropy_coef, value_coef,
    n_steps, max_grad_norm: algorithms/hogwild.py, at their defaults there) and how frames reach
    the agent on Mario (thesis 3.1.3; mario.Preprocess; the small envs ignore these three)."""

    frame_skip: int = 4  # emulator frames per agent step (the agent sees the max of the last two)
    frame_stack: int = 4  # the last frames stacked as the network's input channels
    stall_steps: int = 400  # an episode ends after this many agent steps without a new best x (0: never)


def check_config(config: A3CConfig) -> None:
    """One sentence for values that would make the run meaningless or hang."""
    hogwild.check_actor_critic(config, "a3c")
    for key in ("frame_skip", "frame_stack"):
        if getattr(config, key) < 1:
            raise InputError(f"{key} must be at least 1, not {getattr(config, key)}")
    if config.stall_steps < 0:
        raise InputError(f"stall_steps must be 0 (off) or more, not {config.stall_steps}")


def preprocess(config: A3CConfig) -> mario.Preprocess:
    return mario.Preprocess(frame_skip=config.frame_skip, frame_stack=config.frame_stack, stall_steps=config.stall_steps)


# ---------------------------------------------------------------- the network


class Encoder(nn.Sequential):
    """Thesis 3.1.2: four 3x3 convolutions, 32 filters, stride 2, padding 1, ELU after each."""

    def __init__(self, channels: int) -> None:
        layers: list[nn.Module] = []
        for i in range(4):
            layers += [nn.Conv2d(channels if i == 0 else 32, 32, 3, stride=2, padding=1), nn.ELU()]
        super().__init__(*layers, nn.Flatten())

    @staticmethod
    def features(size: int = 84) -> int:
        for _ in range(4):
            size = (size + 1) // 2
        return 32 * size * size


class VectorEncoder(nn.Sequential):
    """A state vector's encoder: two fully connected layers of 64 units, ELU after each."""

    FEATURES = 64

    def __init__(self, inputs: int) -> None:
        super().__init__(nn.Linear(inputs, self.FEATURES), nn.ELU(), nn.Linear(self.FEATURES, self.FEATURES), nn.ELU())


def encoder(shape: tuple[int, ...]) -> tuple[nn.Module, int]:
    """The input encoder an observation of `shape` implies, and its feature count: the conv stack for
    (stack, size, size) frames, the MLP for vectors."""
    if len(shape) == 3:
        return Encoder(shape[0]), Encoder.features(shape[1])
    if len(shape) == 1:
        return VectorEncoder(shape[0]), VectorEncoder.FEATURES
    raise ValueError(f"no encoder for observations of shape {shape}")


class ActorCritic(hogwild.RecurrentActorCritic):
    """Encoder (chosen from the observation's shape) -> LSTM 256 -> policy logits and value."""

    def __init__(self, shape: tuple[int, ...], n_actions: int, hidden: int = 256) -> None:
        super().__init__(*encoder(shape), n_actions, hidden)


def spaces(env: str, config: A3CConfig) -> tuple[tuple[int, ...], int]:
    """(observation shape, number of actions) of an env family as the agent sees it."""
    if env == mario.FAMILY:
        return (config.frame_stack, mario.Preprocess.size, mario.Preprocess.size), mario.N_ACTIONS
    spec = classic.SPECS[env]
    return (spec.obs_dim,), spec.n_actions


def frames(obs: np.ndarray, device: str = "cpu") -> torch.Tensor:
    """A stacked uint8 observation as the network's (1, stack, 84, 84) float input in [0, 1]."""
    return torch.from_numpy(np.asarray(obs)).unsqueeze(0).to(device).float().div_(255.0)


# ---------------------------------------------------------------- the problem


RECORD_JPEG = 80  # recorded images: the screen about 20 KB instead of 184 KB raw


@dataclass
class Problem(hogwild.Problem[A3CConfig]):
    """Super Mario Bros 1-1 under the run's reward setting (with ICM's bonus in algorithms/icm.py)."""

    def make_env(self) -> gym.Env:
        return mario.make_env(self.reward, preprocess(self.config))

    def make_model(self) -> ActorCritic:
        return ActorCritic(*spaces(mario.FAMILY, self.config))

    def inputs(self, obs: Any) -> torch.Tensor:
        return frames(obs, self.device)

    def finished(self, info: dict[str, Any], steps: int, ret: float) -> dict[str, Any]:
        return asdict(mario.finished(info, steps, ret))

    def train_figures(self, episodes: list[dict[str, Any]]) -> dict[str, float]:
        if not episodes:
            return {}
        return {
            "train_progress_mean": float(np.mean([e["progress"] for e in episodes])),
            "train_return_ext": float(np.mean([e["ret"] for e in episodes])),
            **({"train_return_int": float(np.mean([e["return_int"] for e in episodes]))} if "return_int" in episodes[0] else {}),
        }

    def summarise(self, episodes: list[dict[str, Any]]) -> dict[str, float]:
        return mario.summarise([mario.Episode(**e) for e in episodes])

    def record_view(self, rec: Any, env: Any, obs: Any) -> None:
        if rec.slot == 0:  # images of the first recorded episode only (size, time)
            rec.image_stack("frames", obs, jpeg_quality=RECORD_JPEG)  # what the agent saw to choose
            rec.image("screen", mario.screen(env), jpeg_quality=RECORD_JPEG)  # the screen it came from

    def record_step(self, rec: Any, info: dict[str, Any], action: int, reward_ext: float, reward_int: float) -> None:
        rec.scalar("x_pos", info["x_pos"])
        rec.scalar("progress", info["progress"])
        super().record_step(rec, info, action, reward_ext, reward_int)

    def record_outcome(self, rec: Any, episode: dict[str, Any], reward_int: float) -> None:
        rec.outcome(progress_max=episode["progress"], flag=float(episode["flag"]), return_ext=episode["ret"], return_int=reward_int)


@dataclass
class ClassicProblem(hogwild.Problem[A3CConfig]):
    """CartPole or MountainCar (harness/envs/classic.py) under the run's reward setting: the state
    vector through the MLP encoder; training workers start their env streams from the run's seed."""

    family: str = classic.CARTPOLE

    def make_env(self) -> gym.Env:
        return classic.make_env(self.family, self.reward)

    def make_model(self) -> ActorCritic:
        return ActorCritic(*spaces(self.family, self.config))

    def first_reset_seed(self, run_seed: int, rank: int) -> int:
        return train_seed(run_seed, rank)

    def inputs(self, obs: Any) -> torch.Tensor:
        return torch.as_tensor(np.asarray(obs, dtype=np.float32)).unsqueeze(0).to(self.device)

    def finished(self, info: dict[str, Any], steps: int, ret: float) -> dict[str, Any]:
        return asdict(classic.finished(info, steps, ret))

    def train_figures(self, episodes: list[dict[str, Any]]) -> dict[str, float]:
        if not episodes:
            return {}
        return {
            "train_return_mean": float(np.mean([e["ret"] for e in episodes])),
            "train_success_rate": float(np.mean([e["success"] for e in episodes])),
            **({"train_return_int": float(np.mean([e["return_int"] for e in episodes]))} if "return_int" in episodes[0] else {}),
        }

    def summarise(self, episodes: list[dict[str, Any]]) -> dict[str, float]:
        return classic.summarise(self.family, [classic.Episode(**{k: e[k] for k in ("steps", "ret", "success")}) for e in episodes])

    def record_outcome(self, rec: Any, episode: dict[str, Any], reward_int: float) -> None:
        rec.outcome(success=float(episode["success"]), return_ext=episode["ret"], return_int=reward_int)


def problem(ctx: RunContext, bonus: Any = None) -> hogwild.Problem[A3CConfig]:
    """The run's problem: Mario's, or the small envs' for their families."""
    if ctx.spec.env == mario.FAMILY:
        return Problem(ctx.spec.reward, ctx.config, bonus, device=ctx.device)
    return ClassicProblem(ctx.spec.reward, ctx.config, bonus, device=ctx.device, family=ctx.spec.env)


# ---------------------------------------------------------------- the run


def train_with(ctx: RunContext, problem: hogwild.Problem[A3CConfig]) -> dict[str, Any]:
    """The whole run: Hogwild training, an evaluation row at each snapshot, a checkpoint of the shared
    weights, Adam state and counters after each (a stopped run resumes from the last), final weights saved.

    A resumed run is not bit-identical to an uninterrupted one (its workers start new episodes with new
    seeds): its first row after the resume says where it resumed (`resumed_from_step`), and so does its
    summary (`resumed_at`, every resume's step)."""
    env = problem.make_env()
    resume, (budget, _) = hogwild_state.resume_from(ctx), problem.schedule(ctx.spec)
    resumed_at = resume.resumed_at if resume is not None else ()
    figures: dict[str, float] = {}
    steps, episodes = (resume.step, resume.episodes) if resume is not None else (0, 0)
    state: dict[str, Any] = {}
    note = {"resumed_from_step": resumed_at[-1]} if resumed_at else {}  # on the first row after a resume only
    for steps, episodes, state, train in hogwild.hogwild(ctx, problem, resume):
        point = len(ctx.metrics.rows)  # the evaluation point's index, also after a resume

        def record(e: int, steps: int = steps, episodes: int = episodes) -> Any:
            return ctx.rollout(e, episode=episodes, env_step=steps, note=f"evaluation episode {e}, actions sampled from the policy")

        figures = hogwild.evaluate(problem, env, state, eval_seed(ctx.spec.seed, point), ctx.eval_episodes, record)
        ctx.log(episode=episodes, env_step=steps, **figures, **train, **note)
        if steps < budget:  # (after the last row a stopped run redoes the last interval rather than nothing)
            ctx.checkpoint(hogwild_state.checkpoint_state(state, steps, episodes, resumed_at))
        note = {}
    env.close()
    save_checkpoint(ctx.run_dir / CHECKPOINT, {"config": asdict(problem.config), **{k: v for k, v in state.items() if k != "adam"}})
    keep = (*FAMILIES[ctx.spec.env].metric_names, "return_mean", "return_ext", "return_int")
    noted = {"resumed_at": ",".join(map(str, resumed_at))} if resumed_at else {}  # absent from an uninterrupted run
    return {"episodes": episodes, "env_steps": steps, **{k: figures[k] for k in keep if k in figures}, **noted}


def train(ctx: RunContext) -> dict[str, Any]:
    return train_with(ctx, problem(ctx))


ENVS = {mario.FAMILY: mario.REWARDS, **{family: spec.rewards for family, spec in classic.SPECS.items()}}
# The small envs' defaults (module docstring).
CLASSIC = {"lr": 1e-3, "gamma": 0.98, "gae_lambda": 0.95, "value_coef": 0.25, "entropy_coef": 0.05, "n_steps": 20}
ENV_CONFIG = {family: CLASSIC for family in classic.SPECS}
# FrozenLake (the curiosity control) pays at most +1 an episode and the ICM's bonus is about 1e-3 a step, so
# 0.05's entropy bonus (0.07 a step) keeps the policy uniform: on seed 100, left out of the committed runs,
# a3c-icm's entropy was still 1.371 of 1.386 with no success after 100k steps. The published control's PPO
# (RLlib) has no entropy bonus (entropy_coeff 0.0, its default); with 0.0 that seed's a3c-icm evaluated at
# 1.0 after 100k steps and its a3c at 0. Both plugins take it, so A3C is judged beside ICM at equal settings.
ENV_CONFIG[classic.FROZEN_LAKE] = {**CLASSIC, "entropy_coef": 0.0}
A3C = Algorithm(
    name="a3c",
    envs=ENVS,
    config=A3CConfig,
    train=train,
    budget_units=("steps",),
    default_budget=20_000,
    default_eval_every=5_000,
    default_eval_episodes=3,
    description="A3C (Hogwild workers, shared Adam, GAE) on Super Mario Bros 1-1, CartPole, MountainCar, FrozenLake",
    validate=check_config,
    env_config=ENV_CONFIG,
    resumable=True,
    resume_exact=False,
    resources=hogwild.resources,
)
