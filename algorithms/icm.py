"""The intrinsic curiosity module (Pathak et al. 2017; thesis 3.2, eqs. 17-22); plugin `a3c-icm`.

It plugs into A3C's Hogwild loop (algorithms/hogwild.py), on A3C's problems (algorithms/a3c.py: Mario,
CartPole, MountainCar), as its exploration bonus (the loop is not copied):

- features phi(s) from an encoder of the same shape as the policy's (its own weights): the conv stack
  for frames, the MLP for state vectors;
- inverse model g(phi(s_t), phi(s_t+1)) -> logits of a_t, loss L_I = cross-entropy (eq. 19);
- forward model f(phi(s_t), a_t) -> phi'(s_t+1), loss L_F = ||phi' - phi(s_t+1)||^2 / 2 (eq. 20);
- intrinsic reward r_i = eta / 2 ||phi' - phi(s_t+1)||^2 (eq. 21), added to the extrinsic reward
  (under reward `none` it is the only reward);
- joint loss lambda * (A3C loss) + (1 - beta) L_I + beta L_F (eq. 22), one optimiser for both.

Both losses train the encoder, as eq. 22 minimises over the ICM's parameters with both and as
Pathak et al.'s code does (no stop-gradient on phi(s_t) or phi(s_t+1)): the inverse loss keeps the
features to what the agent can affect, and so stops the forward loss from shrinking them to nothing.
`forward_detach=true` is Burda et al.'s (2018) later convention instead: the forward loss sees
detached features, so the inverse loss alone trains the encoder.

Loss scales, per sample, as in Pathak et al.'s code: there the policy's loss is a batch mean times
the rollout length 20 (so a sum: weight 1 per sample) and the ICM's is PREDICTION_LR_SCALE = 10 times
the same (weight 10), which is eq. 22 with lambda = 0.1 divided by lambda. So here every loss is a sum
over the segment and the minimised loss is eq. 22 / lambda = (A3C loss) + ((1 - beta) L_I + beta L_F)
/ lambda: the same minimiser as eq. 22, and the policy's gradient has the scale of plain A3C's (its
clipping at max_grad_norm means the same). The policy's and the ICM's gradients are clipped to
max_grad_norm apart, as Pathak et al. do (`joint_clip=true`: one norm over both).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from algorithms import a3c, hogwild
from harness.envs import classic, mario
from harness.plugin import Algorithm, InputError, RunContext


@dataclass(frozen=True)
class ICMConfig(a3c.A3CConfig):
    beta: float = 0.2  # forward vs inverse loss weight
    policy_weight: float = 0.1  # lambda: the A3C loss's weight against the curiosity losses (eq. 22)
    eta: float = 0.01  # intrinsic reward scale
    hidden: int = 256  # units of the inverse and forward models' hidden layers
    forward_detach: bool = False  # true: the forward loss sees detached features (Burda et al.), not eq. 22's
    joint_clip: bool = False  # true: one gradient norm clip over policy and ICM together, not Pathak's apart


class ICM(nn.Module):
    def __init__(self, shape: tuple[int, ...], n_actions: int, hidden: int = 256, forward_detach: bool = False) -> None:
        super().__init__()
        self.n_actions = n_actions
        self.forward_detach = forward_detach
        self.encoder, features = a3c.encoder(shape)
        self.inverse = nn.Sequential(nn.Linear(2 * features, hidden), nn.ELU(), nn.Linear(hidden, n_actions))
        self.forward_model = nn.Sequential(nn.Linear(features + n_actions, hidden), nn.ELU(), nn.Linear(hidden, features))

    def forward(self, frames: torch.Tensor, actions: torch.Tensor):
        """(phi(s_t+1), phi'(s_t+1), inverse logits) for the n transitions of a segment's n + 1 frames.

        frames: (n + 1, *shape), s_0 .. s_n (the segment's observations, then its last next observation);
        actions: (n,), a_t taken in s_t. Each frame is encoded once: phi(s_t+1) of one transition is
        phi(s_t) of the next."""
        phi_all = self.encoder(frames)
        phi, phi_next = phi_all[:-1], phi_all[1:]
        logits = self.inverse(torch.cat([phi, phi_next], 1))
        onehot = F.one_hot(actions, self.n_actions).float()
        if self.forward_detach:
            phi, phi_next = phi.detach(), phi_next.detach()
        predicted = self.forward_model(torch.cat([phi, onehot], 1))
        return phi_next, predicted, logits


@dataclass
class Segment:
    """The ICM's one pass over a segment: its intrinsic rewards and, for the update, its losses."""

    config: ICMConfig
    phi_next: torch.Tensor  # (n, features)
    predicted: torch.Tensor  # (n, features): the forward model's phi'(s_t+1)
    logits: torch.Tensor  # (n, actions): the inverse model's
    actions: torch.Tensor  # (n,)

    @property
    def rewards(self) -> torch.Tensor:
        """(n,): eq. 21, eta / 2 ||phi' - phi(s_t+1)||^2, detached (a reward, not a loss)."""
        return self.config.eta / 2 * (self.predicted - self.phi_next).detach().pow(2).sum(1)

    def loss(self, policy_loss: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """Eq. 22 / lambda, every term summed over the segment (module docstring); the figures are per sample."""
        inverse = F.cross_entropy(self.logits, self.actions, reduction="sum")
        forward = 0.5 * (self.predicted - self.phi_next).pow(2).sum()
        beta, n = self.config.beta, len(self.actions)
        total = policy_loss + ((1 - beta) * inverse + beta * forward) / self.config.policy_weight
        return total, {"loss_inverse": inverse.item() / n, "loss_forward": forward.item() / n}


@dataclass
class Curiosity:
    """The bonus object the Hogwild loop calls (hogwild.Bonus)."""

    config: ICMConfig
    module: ICM
    extrinsic: bool  # False under reward `none`: curiosity is the whole reward

    def segment(self, frames: torch.Tensor, actions: torch.Tensor) -> Segment:
        """One encoding of frames (n + 1, *shape) for the transitions of actions (n,): rewards, then the loss."""
        phi_next, predicted, logits = self.module(frames, actions)
        return Segment(self.config, phi_next, predicted, logits, actions)

    def replace_extrinsic(self) -> bool:
        return not self.extrinsic

    def clip_apart(self) -> bool:
        return not self.config.joint_clip


def make(config: ICMConfig, reward: str, env: str = mario.FAMILY) -> Curiosity:
    """A fresh module for env family `env` (module-level, so the A3C workers can build their own copy after spawn)."""
    module = ICM(*a3c.spaces(env, config), config.hidden, config.forward_detach)
    return Curiosity(config, module, extrinsic=reward != "none")


def check_config(config: ICMConfig) -> None:
    a3c.check_config(config)
    if not 0 <= config.beta <= 1 or config.policy_weight <= 0 or config.eta < 0:
        raise InputError("beta must lie in [0, 1], policy_weight above 0 and eta at least 0")


# Per family, over A3C's small-env defaults: on frozen-lake the intrinsic reward scale of the published
# positive control (Ray RLlib's rllib/examples/curiosity/intrinsic_curiosity_model_based_curiosity.py:
# eta 0.05, beta 0.2 as ours; its separate ICM learning rate, 5e-4, has no counterpart here, where one
# optimiser trains policy and ICM). Taken as published, not tuned on any seed.
ENV_CONFIG = {**a3c.ENV_CONFIG, classic.FROZEN_LAKE: {**a3c.ENV_CONFIG[classic.FROZEN_LAKE], "eta": 0.05}}


def train(ctx: RunContext) -> dict[str, Any]:
    bonus = functools.partial(make, ctx.config, ctx.spec.reward, ctx.spec.env)
    return a3c.train_with(ctx, a3c.problem(ctx, bonus))


A3C_ICM = Algorithm(
    name="a3c-icm",
    envs=a3c.ENVS,
    config=ICMConfig,
    train=train,
    budget_units=("steps",),
    default_budget=a3c.A3C.default_budget,
    default_eval_every=a3c.A3C.default_eval_every,
    default_eval_episodes=a3c.A3C.default_eval_episodes,
    description="A3C with the intrinsic curiosity module (Pathak et al. 2017) on Super Mario Bros 1-1, CartPole, MountainCar, FrozenLake",
    validate=check_config,
    env_config=ENV_CONFIG,
    resumable=True,
    resume_exact=False,
    resources=hogwild.resources,
)
