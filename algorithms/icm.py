"""The intrinsic curiosity module (Pathak et al. 2017; thesis 3.2, eqs. 17-22); plugin `a3c-icm`.

It plugs into A3C's Hogwild loop (algorithms/hogwild.py), on A3C's Mario problem (algorithms/a3c.py),
as its exploration bonus (the loop is not copied):

- features phi(s) from a conv encoder of the same shape as the policy's (its own weights);
- inverse model g(phi(s_t), phi(s_t+1)) -> logits of a_t, loss L_I = cross-entropy (eq. 19);
- forward model f(phi(s_t), a_t) -> phi'(s_t+1), loss L_F = ||phi' - phi(s_t+1)||^2 / 2 (eq. 20);
- intrinsic reward r_i = eta / 2 ||phi' - phi(s_t+1)||^2 (eq. 21), added to the extrinsic reward
  (under reward `none` it is the only reward);
- joint loss lambda * (A3C loss) + (1 - beta) L_I + beta L_F (eq. 22), one optimiser for both.

The forward loss does not reach the encoder (its inputs are detached): the features are learned by
the inverse model alone, as the paper intends, so that they keep only what the agent can affect and
the forward model cannot make prediction trivial by shrinking them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from algorithms import a3c
from harness.envs import mario
from harness.plugin import Algorithm, InputError, RunContext


@dataclass(frozen=True)
class ICMConfig(a3c.A3CConfig):
    beta: float = 0.2  # forward vs inverse loss weight
    policy_weight: float = 0.1  # lambda: the A3C loss's weight against the curiosity losses
    eta: float = 0.01  # intrinsic reward scale
    hidden: int = 256


class ICM(nn.Module):
    def __init__(self, channels: int, n_actions: int, hidden: int = 256) -> None:
        super().__init__()
        features = a3c.Encoder.features()
        self.n_actions = n_actions
        self.encoder = a3c.Encoder(channels)
        self.inverse = nn.Sequential(nn.Linear(2 * features, hidden), nn.ELU(), nn.Linear(hidden, n_actions))
        self.forward_model = nn.Sequential(nn.Linear(features + n_actions, hidden), nn.ELU(), nn.Linear(hidden, features))

    def forward(self, obs: torch.Tensor, next_obs: torch.Tensor, actions: torch.Tensor):
        """(phi(s_t+1), phi'(s_t+1), inverse logits) for a batch of transitions."""
        phi, phi_next = self.encoder(obs), self.encoder(next_obs)
        logits = self.inverse(torch.cat([phi, phi_next], 1))
        onehot = F.one_hot(actions, self.n_actions).float()
        predicted = self.forward_model(torch.cat([phi.detach(), onehot], 1))
        return phi_next.detach(), predicted, logits


@dataclass
class Curiosity:
    """The bonus object the Hogwild loop calls (hogwild.Bonus)."""

    config: ICMConfig
    module: ICM
    extrinsic: bool  # False under reward `none`: curiosity is the whole reward

    def rewards(self, obs: torch.Tensor, next_obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            phi_next, predicted, _ = self.module(obs, next_obs, actions)
            return self.config.eta / 2 * (predicted - phi_next).pow(2).sum(1)

    def loss(self, policy_loss: torch.Tensor, obs: torch.Tensor, next_obs: torch.Tensor, actions: torch.Tensor):
        phi_next, predicted, logits = self.module(obs, next_obs, actions)
        inverse = F.cross_entropy(logits, actions)
        forward = 0.5 * (predicted - phi_next).pow(2).sum(1).mean()
        beta = self.config.beta
        total = self.config.policy_weight * policy_loss + (1 - beta) * inverse + beta * forward
        return total, {"loss_inverse": inverse.item(), "loss_forward": forward.item()}

    def replace_extrinsic(self) -> bool:
        return not self.extrinsic


def make(config: ICMConfig, reward: str) -> Curiosity:
    """A fresh module (module-level, so the A3C workers can build their own copy after spawn)."""
    return Curiosity(config, ICM(config.frame_stack, mario.N_ACTIONS, config.hidden), extrinsic=reward != "none")


def check_config(config: ICMConfig) -> None:
    a3c.check_config(config)
    if not 0 <= config.beta <= 1 or config.policy_weight <= 0 or config.eta < 0:
        raise InputError("beta must lie in [0, 1], policy_weight above 0 and eta at least 0")


def train(ctx: RunContext) -> dict[str, Any]:
    bonus = functools.partial(make, ctx.config, ctx.spec.reward)
    return a3c.train_with(ctx, a3c.Problem(ctx.spec.reward, ctx.config, bonus, device=ctx.device))


A3C_ICM = Algorithm(
    name="a3c-icm",
    envs=a3c.MARIO,
    config=ICMConfig,
    train=train,
    budget_units=("steps",),
    default_budget=a3c.A3C.default_budget,
    default_eval_every=a3c.A3C.default_eval_every,
    default_eval_episodes=a3c.A3C.default_eval_episodes,
    description="A3C with the intrinsic curiosity module (Pathak et al. 2017) on Super Mario Bros 1-1",
    validate=check_config,
)
