"""DDPG with hindsight experience replay (HER), as its authors ran it: end-to-end RL from the env's reward.

The other reading of the thesis's "existing baseline (Actor-critic) for e2e learning" (ch. 1.3, 4.1):
in 2019 the existing end-to-end method for FetchPickAndPlace was DDPG + HER (Andrychowicz et al. 2017;
Plappert et al. 2018), which learns it from the sparse reward alone. One network acts over the whole
episode with all four action dimensions, as `bc-e2e` does, but learns from the reward, not the expert.

This file is the whole algorithm (its episode buffer and normaliser in algorithms/her_replay.py), written
to follow openai/baselines `baselines/her/` (the HER authors' code) item by item: every entry of its
`DEFAULT_PARAMS` (`experiment/config.py`) is a field of `DDPGHERConfig` below with the same default, and
the choices where Stable-Baselines3 differs (the target networks blended after every gradient step, no
target clip, no action penalty, no random actions, goal statistics of the env's goals, the achieved goal
as an input, torch's layer init) are fields too, so that behaviour stays reachable by `--set`.
docs/fig12.md has the item-by-item table with baselines' file and line for each. In one cycle
(`train_every` episodes, baselines' rollout_batch_size 2):

1. each episode is played with the actor's action plus Gaussian noise (`noise_std`), clipped, and with
   probability `random_eps` replaced by a uniform random action; it is stored whole (observations and
   achieved goals at 51 instants, goals and actions at 50) in an episode buffer, and the normaliser is
   fitted on 50 transitions sampled from it the way training samples them (relabelled goals included);
2. `gradient_steps` updates (baselines' n_batches 40) of `batch_size` transitions, each drawn uniformly
   over stored episodes and times, its goal replaced with probability 1 - 1/(1 + k) by an achieved goal
   of a later instant of the same episode ("future", k = 4), the reward recomputed by the env's
   `compute_reward`. Critic: the squared error to r + gamma Q'(o', g, pi'(o', g)), clipped to
   [-1/(1 - gamma), 0]; actor: -Q(o, g, pi(o, g)) + action_l2 pi^2. Both gradients come from one
   forward pass, before either network moves (baselines' one `sess.run`), then Adam steps both;
3. the target networks are blended once: target <- polyak target + (1 - polyak) main.

Networks see (o, g), each standardised by its running statistics and clipped at 5 after clipping the
raw values at 200; the actor is tanh-squashed; hidden layers ReLU, Xavier-uniform weights, zero biases.

Departures, each forced by the harness or too small to matter (docs/fig12.md): episodes run one after
another in one env, not two side by side, so the second episode of a cycle acts on statistics that
already include the first; each episode stores all 50 transitions (baselines' current code drops the
50th when its vec env reports the time limit, the code of the 2018 paper kept it); the evaluation is
the harness's (`eval_episodes` deterministic episodes every `eval_every` training episodes, on seeds of
their own) instead of baselines' 10 test rollouts per epoch; Adam adds its epsilon to the
bias-corrected root (torch) where baselines' MpiAdam adds it before the correction (1e-8 either way);
the statistics accumulate in float64 (baselines: float32).

Rewards: `sparse` is the env's own -1 / 0; `dense` (FetchPickAndPlace only) is
FetchPickAndPlaceDense-v4's, minus the block's distance to the goal; relabelled rewards come from the
same `compute_reward`, so under the same setting. The target clip assumes rewards in [-1, 0]: `dense`
can fall below -1 a step, the clip still bounds the return by -1/(1 - gamma) as baselines does.

Protocol, as the BC plugins': training episode k resets with `train_seed(seed, k)`; the deterministic
policy (no noise) is evaluated at episode 0, every `eval_every` training episodes and at the end, on
`eval_episodes` episodes with `eval_seed(seed, j)`, in an env of its own. One numpy Generator (seeded
with the run seed) draws every random number after the networks' init (torch, seeded likewise); a
checkpoint at every evaluation point (networks, targets, optimisers, the stored episodes, the
normaliser's sums, the counters, the generator) lets a stopped run continue bit for bit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from algorithms.her_replay import EpisodeBuffer, Normaliser
from harness.envs import fetch
from harness.plugin import Algorithm, InputError, RunContext, eval_seed, one_process, train_seed


@dataclass(frozen=True)
class DDPGHERConfig:
    # ---- baselines DEFAULT_PARAMS, item by item (experiment/config.py), with their defaults
    layers: int = 3  # hidden layers, actor and critic ('layers')
    hidden: int = 256  # units per hidden layer ('hidden')
    actor_lr: float = 1e-3  # Adam learning rate of the actor ('pi_lr')
    critic_lr: float = 1e-3  # Adam learning rate of the critic ('Q_lr')
    buffer_size: int = 1_000_000  # replay capacity in transitions, at most MAX_BUFFER ('buffer_size'; a run holds at most budget x 50)
    polyak: float = 0.95  # target <- polyak target + (1 - polyak) main ('polyak')
    action_l2: float = 1.0  # actor loss penalty on the squared action ('action_l2')
    clip_obs: float = 200.0  # raw observations and goals clipped to +-this before normalising ('clip_obs')
    train_every: int = 2  # training episodes per cycle, one update round after each cycle ('rollout_batch_size')
    gradient_steps: int = 40  # updates per cycle ('n_batches')
    batch_size: int = 256  # transitions per update ('batch_size')
    random_eps: float = 0.3  # probability of a uniformly random action in training ('random_eps')
    noise_std: float = 0.2  # Gaussian noise on the actor's action in training, times max_u = 1 ('noise_eps'; 0: none)
    goal_selection: str = "future"  # HER goals: future (baselines' 'replay_strategy'), final, episode, or none (no relabelling)
    n_sampled_goal: int = 4  # HER's k: a goal is relabelled with probability 1 - 1/(1 + k) ('replay_k')
    norm_eps: float = 0.01  # the normaliser's smallest standard deviation ('norm_eps')
    norm_clip: float = 5.0  # standardised inputs clipped to +-this ('norm_clip')
    # ---- not in DEFAULT_PARAMS but fixed in baselines' code (her.py, ddpg.py, actor_critic.py, util.py)
    gamma: float = 0.98  # discount: 1 - 1/T with T = 50 steps (config.prepare_params)
    clip_target: bool = True  # the critic's target clipped to [-1/(1 - gamma), 0] (configure_ddpg, clip_return)
    target_update: str = "cycle"  # blend the targets once per cycle ("cycle", her.py) or after every update ("step", SB3)
    joint_update: bool = True  # both losses from one forward before either net moves (True) or the critic first (SB3)
    goal_stats: str = "relabelled"  # fit the goal normaliser on training's relabelled goals, or the env's ("env", SB3)
    inputs: str = "obs-goal"  # network input (o, g), or (o, achieved goal, g) as SB3's dict policy ("obs-achieved-goal")
    init: str = "xavier"  # hidden and output weights: Xavier-uniform, zero biases (util.nn), or torch's default ("torch")
    learning_starts: int = 0  # env steps of uniform random actions before the first update (baselines: 0; SB3's zoo: 1000)
    normalise: bool = True  # standardise inputs by running statistics (baselines always does)


GOALS = ("future", "final", "episode", "none")
TARGET_UPDATES = ("cycle", "step")
GOAL_STATS = ("relabelled", "env")
INPUTS = ("obs-goal", "obs-achieved-goal")
INITS = ("xavier", "torch")
MAX_BUFFER = 1_000_000  # a full buffer checkpoints to ~150 MB; a checkpoint may unpack to 1 GiB at most
MAX_U = 1.0  # the Fetch action bound ('max_u')


def validate(config: DDPGHERConfig) -> None:
    """Values the types allow but DDPG + HER cannot take, each as one sentence."""
    if min(config.actor_lr, config.critic_lr) <= 0 or not 0 < config.gamma <= 1 or not 0 <= config.polyak < 1:
        raise InputError("ddpg-her: actor_lr and critic_lr must be positive, gamma in (0, 1] and polyak in [0, 1)")
    if min(config.batch_size, config.hidden, config.layers, config.train_every) <= 0:
        raise InputError("ddpg-her: batch_size, hidden, layers and train_every must be positive")
    if not fetch.EPISODE_STEPS <= config.buffer_size <= MAX_BUFFER:
        raise InputError(f"ddpg-her: buffer_size must hold one episode ({fetch.EPISODE_STEPS} transitions) and at most {MAX_BUFFER}")
    if min(config.n_sampled_goal, config.learning_starts, config.gradient_steps, config.noise_std, config.action_l2) < 0:
        raise InputError("ddpg-her: n_sampled_goal, learning_starts, gradient_steps, noise_std and action_l2 must be at least 0")
    if not 0 <= config.random_eps <= 1 or min(config.norm_eps, config.norm_clip, config.clip_obs) <= 0:
        raise InputError("ddpg-her: random_eps must be in [0, 1], norm_eps, norm_clip and clip_obs positive")
    for name, value, allowed in (
        ("goal_selection", config.goal_selection, GOALS),
        ("target_update", config.target_update, TARGET_UPDATES),
        ("goal_stats", config.goal_stats, GOAL_STATS),
        ("inputs", config.inputs, INPUTS),
        ("init", config.init, INITS),
    ):
        if value not in allowed:
            raise InputError(f"ddpg-her: {name} is one of {', '.join(allowed)}, not {value!r}")


# ---------------------------------------------------------------- the parts


def mlp(inputs: int, hidden: int, layers: int, outputs: int, init: str) -> nn.Sequential:
    """`layers` ReLU layers of `hidden` units and a linear output (baselines' util.nn)."""
    sizes = [inputs] + [hidden] * layers
    parts: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        parts += [nn.Linear(a, b), nn.ReLU()]
    parts.append(nn.Linear(sizes[-1], outputs))
    if init == "xavier":
        for m in parts:
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
    return nn.Sequential(*parts)


class Actor(nn.Module):
    def __init__(self, inputs: int, config: DDPGHERConfig, dim_u: int) -> None:
        super().__init__()
        self.net = mlp(inputs, config.hidden, config.layers, dim_u, config.init)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return MAX_U * torch.tanh(self.net(x))


class Critic(nn.Module):
    def __init__(self, inputs: int, config: DDPGHERConfig, dim_u: int) -> None:
        super().__init__()
        self.net = mlp(inputs + dim_u, config.hidden, config.layers, 1, config.init)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([x, u / MAX_U], dim=1))


# ---------------------------------------------------------------- the learner


@dataclass
class Progress:
    """The run's counters, saved in every checkpoint."""

    episodes: int = 0  # training episodes
    env_steps: int = 0
    updates: int = 0  # gradient steps
    wins: int = 0  # training episodes since the last evaluation point that ended in success
    played: int = 0  # training episodes since the last evaluation point
    critic_loss: float = 0.0  # summed over the updates since the last evaluation point
    actor_loss: float = 0.0
    q_mean: float = 0.0  # the critic's Q(o, g, pi(o, g)), summed likewise
    logged: int = 0  # updates since the last evaluation point


class Learner:
    """DDPG + HER for one env: networks, targets, optimisers, normalisers, the episode buffer and the RNG."""

    def __init__(self, config: DDPGHERConfig, env: gym.Env, seed: int, budget: int) -> None:
        space = env.observation_space
        self.config = config
        self.compute_reward = env.unwrapped.compute_reward  # type: ignore[attr-defined]  # a GoalEnv
        self.dim_o, self.dim_g = space["observation"].shape[0], space["desired_goal"].shape[0]  # type: ignore[index]
        self.dim_u = env.action_space.shape[0]  # type: ignore[index]
        inputs = self.dim_o + self.dim_g * (2 if config.inputs == "obs-achieved-goal" else 1)
        torch.manual_seed(seed)
        self.actor, self.critic = Actor(inputs, config, self.dim_u), Critic(inputs, config, self.dim_u)
        self.actor_target, self.critic_target = Actor(inputs, config, self.dim_u), Critic(inputs, config, self.dim_u)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters()):
            p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr, eps=1e-8, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=config.critic_lr, eps=1e-8, fused=True)
        self.o_stats = Normaliser(self.dim_o, config.norm_eps, config.norm_clip)
        self.g_stats = Normaliser(self.dim_g, config.norm_eps, config.norm_clip)
        episodes = min(config.buffer_size, budget * fetch.EPISODE_STEPS) // fetch.EPISODE_STEPS  # the same run, less memory
        self.buffer = EpisodeBuffer(episodes, self.dim_o, self.dim_g, self.dim_u, fetch.EPISODE_STEPS)
        self.rng = np.random.default_rng(seed)
        self.future_p = 0.0 if config.goal_selection == "none" else 1 - 1 / (1 + config.n_sampled_goal)
        self.clip_return = 1 / (1 - config.gamma) if config.clip_target and config.gamma < 1 else float("inf")

    def inputs(self, o: np.ndarray, ag: np.ndarray, g: np.ndarray) -> torch.Tensor:
        """The networks' input rows for raw (n, dim) arrays: clipped, standardised, concatenated."""
        c = self.config
        raw = (
            ((o, self.o_stats), (ag, self.g_stats), (g, self.g_stats))
            if c.inputs == "obs-achieved-goal"
            else ((o, self.o_stats), (g, self.g_stats))
        )
        parts = [np.clip(v, -c.clip_obs, c.clip_obs) for v, _ in raw]  # only what the networks see
        if c.normalise:
            parts = [stats(v) for v, (_, stats) in zip(parts, raw, strict=True)]
        return torch.from_numpy(np.concatenate(parts, axis=1, dtype=np.float32))

    def act(self, obs: dict, explore: bool, random: bool = False) -> np.ndarray:
        """The actor's action for one observation; in training with noise and `random_eps` random actions
        (baselines' get_actions), or uniform when `random` (the warm-up)."""
        c, rng = self.config, self.rng
        if random:
            return rng.uniform(-MAX_U, MAX_U, self.dim_u).astype(np.float32)
        x = self.inputs(obs["observation"][None], obs["achieved_goal"][None], obs["desired_goal"][None])
        with torch.inference_mode():
            u = self.actor(x)[0].numpy().astype(np.float64)
        if explore:
            u = np.clip(u + c.noise_std * MAX_U * rng.standard_normal(self.dim_u), -MAX_U, MAX_U)
            if rng.uniform() < c.random_eps:
                u = rng.uniform(-MAX_U, MAX_U, self.dim_u)
        return u.astype(np.float32)

    def store(self, episode: dict[str, np.ndarray]) -> None:
        """The episode into the buffer, then the normaliser fitted on T transitions sampled from it as
        training samples them (baselines' store_episode)."""
        self.buffer.store(episode, self.rng)
        if not self.config.normalise:
            return
        T = fetch.EPISODE_STEPS
        one = EpisodeBuffer(1, self.dim_o, self.dim_g, self.dim_u, T)
        one.store(episode, self.rng)
        p = self.future_p if self.config.goal_stats == "relabelled" else 0.0
        s = one.sample(self.rng, T, p, self.config.goal_selection if p else "future")
        c = self.config
        self.o_stats.update(np.clip(s["o"], -c.clip_obs, c.clip_obs))
        self.g_stats.update(np.clip(s["g"], -c.clip_obs, c.clip_obs))

    def update(self) -> tuple[float, float, float]:
        """One gradient step of critic and actor on a relabelled batch: (critic loss, actor loss, mean Q)."""
        c = self.config
        s = self.buffer.sample(self.rng, c.batch_size, self.future_p, c.goal_selection)
        r = torch.from_numpy(np.asarray(self.compute_reward(s["ag2"], s["g"], None), dtype=np.float32)).unsqueeze(1)
        x, x2, u = self.inputs(s["o"], s["ag"], s["g"]), self.inputs(s["o2"], s["ag2"], s["g"]), torch.from_numpy(s["u"])
        with torch.no_grad():
            y = (r + c.gamma * self.critic_target(x2, self.actor_target(x2))).clamp_(-self.clip_return, 0.0)
        critic_loss = (y - self.critic(x, u)).pow(2).mean()
        if not c.joint_update:  # SB3: the critic moves first, the actor then follows the moved critic
            apply(self.critic_opt, self.critic, critic_loss)
        pi = self.actor(x)
        q_pi = self.critic(x, pi)
        actor_loss = -q_pi.mean() + c.action_l2 * (pi / MAX_U).pow(2).mean()
        if c.joint_update:  # baselines: both gradients before either net moves
            critic_grads = torch.autograd.grad(critic_loss, list(self.critic.parameters()))
            apply(self.actor_opt, self.actor, actor_loss)
            apply(self.critic_opt, self.critic, grads=critic_grads)
        else:
            apply(self.actor_opt, self.actor, actor_loss)
        if c.target_update == "step":
            self.blend()
        return float(critic_loss.detach()), float(actor_loss.detach()), float(q_pi.detach().mean())

    def blend(self) -> None:
        """target <- polyak target + (1 - polyak) main, for actor and critic."""
        w = 1.0 - self.config.polyak
        for target, main in ((self.actor_target, self.actor), (self.critic_target, self.critic)):
            torch._foreach_lerp_(list(target.parameters()), list(main.parameters()), w)

    def nets(self) -> Iterator[tuple[str, nn.Module]]:
        yield from (
            ("actor", self.actor),
            ("critic", self.critic),
            ("actor_target", self.actor_target),
            ("critic_target", self.critic_target),
        )


def apply(opt: torch.optim.Optimizer, net: nn.Module, loss: torch.Tensor | None = None, grads: Any = None) -> None:
    """An Adam step of `net` on `grads`, or on `loss`'s gradient with respect to `net` alone."""
    params = list(net.parameters())
    if grads is None:
        assert loss is not None
        grads = torch.autograd.grad(loss, params)
    for p, g in zip(params, grads, strict=True):
        p.grad = g
    opt.step()


class Greedy:
    """The deterministic policy as a Fetch controller."""

    def __init__(self, learner: Learner) -> None:
        self.learner = learner

    def reset(self, obs: dict) -> None:
        pass

    def act(self, obs: dict) -> np.ndarray:
        return self.learner.act(obs, explore=False)


# ---------------------------------------------------------------- checkpoints


def save(ctx: RunContext, learner: Learner, p: Progress) -> None:
    ctx.checkpoint(
        {
            "algorithm": "ddpg-her",
            "progress": dataclasses.asdict(p),
            "nets": {name: net.state_dict() for name, net in learner.nets()},
            "actor_optimizer": learner.actor_opt.state_dict(),
            "critic_optimizer": learner.critic_opt.state_dict(),
            "o_stats": learner.o_stats.state(),
            "g_stats": learner.g_stats.state(),
            "buffer": learner.buffer.state(),
            "rng": learner.rng.bit_generator.state,
        }
    )


def restore(learner: Learner, state: dict[str, Any]) -> Progress:
    """The learner as the checkpoint left it."""
    for name, net in learner.nets():
        net.load_state_dict(state["nets"][name])
    learner.actor_opt.load_state_dict(state["actor_optimizer"])
    learner.critic_opt.load_state_dict(state["critic_optimizer"])
    learner.o_stats.load(state["o_stats"])
    learner.g_stats.load(state["g_stats"])
    learner.buffer.load(state["buffer"])
    learner.rng.bit_generator.state = state["rng"]
    return Progress(**state["progress"])


# ---------------------------------------------------------------- training


def evaluate(ctx: RunContext, env: gym.Env, learner: Learner, p: Progress) -> tuple[float, float]:
    """(success rate, mean return) of the deterministic policy on the run's evaluation seeds."""
    controller, wins, returns = Greedy(learner), 0, 0.0
    for j in range(ctx.eval_episodes):
        seed = eval_seed(ctx.spec.seed, j)
        with ctx.rollout(j, episode=p.episodes, env_step=p.env_steps, note=f"deterministic policy, eval seed {seed}") as rec:
            episode = fetch.rollout(env, controller, seed, record=rec)
        wins += episode.success
        returns += episode.ret
    return wins / ctx.eval_episodes, returns / ctx.eval_episodes


def train_episode(env: gym.Env, learner: Learner, run_seed: int, p: Progress) -> None:
    """One explored training episode of 50 steps into the buffer, then a cycle's updates when one is due:
    every `train_every` episodes once past `learning_starts` steps, the targets blended after them."""
    c, T = learner.config, fetch.EPISODE_STEPS
    obs, _ = env.reset(seed=train_seed(run_seed, p.episodes))
    ep = {k: np.zeros(getattr(learner.buffer, k).shape[1:], np.float32) for k in EpisodeBuffer.KEYS}
    info: dict[str, Any] = {}
    for t in range(T):
        ep["o"][t], ep["ag"][t], ep["g"][t] = obs["observation"], obs["achieved_goal"], obs["desired_goal"]
        u = learner.act(obs, explore=True, random=p.env_steps + t < c.learning_starts)
        ep["u"][t] = u
        obs, _, _, _, info = env.step(u)
    ep["o"][T], ep["ag"][T] = obs["observation"], obs["achieved_goal"]
    learner.store(ep)
    p.episodes, p.env_steps, p.played = p.episodes + 1, p.env_steps + T, p.played + 1
    p.wins += bool(info.get("is_success", 0.0))
    if p.episodes % c.train_every == 0 and p.env_steps > c.learning_starts and c.gradient_steps > 0:
        for _ in range(c.gradient_steps):
            critic_loss, actor_loss, q = learner.update()
            p.critic_loss, p.actor_loss, p.q_mean = p.critic_loss + critic_loss, p.actor_loss + actor_loss, p.q_mean + q
        if c.target_update == "cycle":
            learner.blend()
        p.updates += c.gradient_steps
        p.logged += c.gradient_steps


def train(ctx: RunContext) -> dict[str, Any]:
    make = lambda: fetch.make_goal_env(ctx.spec.env, ctx.spec.reward)  # noqa: E731
    train_env, env = make(), make()  # evaluation has an env of its own
    learner = Learner(ctx.config, train_env, ctx.spec.seed, ctx.budget)

    def point() -> float:
        success, ret = evaluate(ctx, env, learner, p)
        n = p.logged or None
        ctx.log(
            episode=p.episodes,
            env_step=p.env_steps,
            success_rate=success,
            eval_return=ret,
            train_success=p.wins / p.played if p.played else None,
            critic_loss=p.critic_loss / n if n else None,
            actor_loss=p.actor_loss / n if n else None,
            q_mean=p.q_mean / n if n else None,
            updates=p.updates,
        )
        p.wins = p.played = p.logged = 0
        p.critic_loss = p.actor_loss = p.q_mean = 0.0
        return success

    if ctx.resume is not None:
        p = restore(learner, ctx.resume)
        success = None
    else:
        p = Progress()
        success = point()  # episode 0: the untrained policy
    while p.episodes < ctx.budget:
        train_episode(train_env, learner, ctx.spec.seed, p)
        ctx.tick(p.episodes)
        if p.episodes % ctx.eval_every == 0 or p.episodes == ctx.budget:
            success = point()
            save(ctx, learner, p)
    if success is None:  # resumed from the last checkpoint: nothing left to train
        success = float(ctx.metrics.rows[-1]["success_rate"])
    env.close()
    train_env.close()
    return {"episodes": p.episodes, "env_steps": p.env_steps, "success_rate": success, "updates": p.updates}


DDPG_HER = Algorithm(
    name="ddpg-her",
    envs={family: tuple(ids) for family, ids in fetch.GOAL_ENV_IDS.items()},
    config=DDPGHERConfig,
    train=train,
    budget_units=("episodes",),
    default_budget=20000,  # the thesis's e2e budget
    default_eval_every=100,
    default_eval_episodes=100,
    description="end-to-end RL from the env's reward: DDPG with hindsight experience replay, as openai/baselines ran it (future, k=4)",
    validate=validate,
    resumable=True,
    resources=one_process,
)
