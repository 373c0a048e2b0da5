"""DDPG with hindsight experience replay (HER) on FetchPickAndPlace: end-to-end RL from the env's reward.

The other reading of the thesis's "existing baseline (Actor-critic) for e2e learning" (ch. 1.3, 4.1):
in 2019 the existing end-to-end method for this task was DDPG + HER (Andrychowicz et al. 2017), which
learns it from the sparse reward alone. One network acts over the whole episode with all four action
dimensions, as `bc-e2e` does, but learns from the reward, not from the expert. Stable-Baselines3's
`DDPG` with its `HerReplayBuffer` ("future" goals, k = 4) does the learning; this module feeds it the
harness's env family, counts the budget in episodes and evaluates like the BC plugins.

Hyperparameters. rl-baselines3-zoo publishes none for DDPG on this env: its `hyperparams/her.yml`
(kept "only as a reference" since SB3 1.1) lists TQC for FetchPickAndPlace-v1 (k = 4 future, buffer
1e6, batch 1024, gamma 0.95, lr 1e-3, tau 0.05, 3 x 512, two critics), and its only DDPG + HER entries
are commented out (parking-v0: batch 256, gamma 0.95, lr 1e-3, Gaussian noise 0.2, 3 x 256;
FetchReach-v1, FetchPush-v1: noise 0.2, normalised observations, 3 x 256). So the defaults are the HER
authors' own DDPG settings, `DEFAULT_PARAMS` of openai/baselines `baselines/her/experiment/config.py`:
actor and critic 3 x 256, Adam lr 1e-3 for both, buffer 1e6, polyak 0.95 (tau 0.05), batch 256,
gamma 1 - 1/T = 0.98 (T = 50), Gaussian action noise 0.2, replay_k 4 with the future strategy,
observations normalised by running statistics and clipped at 5, and 40 updates per 2 episodes
(n_batches 40 per cycle of rollout_batch_size 2 on one worker). The warm-up, 1000 steps (20 episodes)
of uniform random actions, is the zoo's `learning_starts` of its HER entries (FetchReach-v1,
PandaReach-v1). Not in SB3's DDPG, so not here: baselines' random actions 30% of the time
(`random_eps`), its action L2 penalty (`action_l2`) and its clipped target return.

Rewards: `sparse` is the env's own -1 / 0; `dense` is FetchPickAndPlaceDense-v4's, minus the block's
distance to the goal; HER relabels with the env's `compute_reward`, so under the same setting.

Protocol, as the BC plugins': training episode k resets with `train_seed(seed, k)`; the deterministic
policy (no noise) is evaluated at episode 0, every `eval_every` training episodes and at the end, on
`eval_episodes` episodes with `eval_seed(seed, j)`, in an env of its own. Single process; one seed gives
the same numbers on one kind of CPU. A checkpoint at every evaluation point (networks, optimisers, the
filled part of the replay buffer, normalisation statistics, counters and every RNG SB3 draws from)
lets a stopped run continue bit for bit.
"""

from __future__ import annotations

import dataclasses
import random
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from harness.envs import fetch
from harness.plugin import Algorithm, InputError, RunContext, eval_seed, train_seed


@dataclass(frozen=True)
class DDPGHERConfig:
    learning_rate: float = 1e-3  # Adam, actor and critic alike (baselines: Q_lr = pi_lr = 1e-3)
    gamma: float = 0.98  # discount (baselines: 1 - 1/T, T = 50 steps)
    tau: float = 0.05  # target networks' soft update (baselines: polyak 0.95)
    batch_size: int = 256  # transitions per update, 80% of them relabelled (k = 4)
    buffer_size: int = 1_000_000  # replay capacity in transitions, at most MAX_BUFFER (a run holds at most budget x 50)
    hidden: int = 256  # units per hidden layer, actor and critic
    layers: int = 3  # hidden layers, actor and critic
    noise_std: float = 0.2  # Gaussian exploration noise on the actor's action in training (0: none)
    n_sampled_goal: int = 4  # HER's k: relabelled transitions per real one
    goal_selection: str = "future"  # HER goals: future, final or episode
    learning_starts: int = 1000  # env steps of uniform random actions before the first update
    train_every: int = 2  # training episodes between update rounds (baselines: rollout_batch_size 2)
    gradient_steps: int = 40  # updates per round (baselines: n_batches 40)
    normalise: bool = True  # observations and goals standardised by running statistics, clipped at 5


GOALS = ("future", "final", "episode")
NORM_CLIP = 5.0  # baselines: norm_clip
NORM_EPS = 0.01**2  # baselines' norm_eps 0.01 on the std, as SB3's epsilon on the variance
MAX_BUFFER = 1_000_000  # a full buffer checkpoints to ~540 MB; a checkpoint may unpack to 1 GiB at most


def validate(config: DDPGHERConfig) -> None:
    """Values the types allow but DDPG + HER cannot take, each as one sentence."""
    if config.learning_rate <= 0 or not 0 < config.gamma <= 1 or not 0 < config.tau <= 1:
        raise InputError("ddpg-her: learning_rate must be positive, gamma and tau in (0, 1]")
    if min(config.batch_size, config.hidden, config.layers, config.train_every) <= 0:
        raise InputError("ddpg-her: batch_size, hidden, layers and train_every must be positive")
    if not fetch.EPISODE_STEPS <= config.buffer_size <= MAX_BUFFER:
        raise InputError(f"ddpg-her: buffer_size must hold one episode ({fetch.EPISODE_STEPS} transitions) and at most {MAX_BUFFER}")
    if min(config.n_sampled_goal, config.learning_starts, config.gradient_steps) < 0 or config.noise_std < 0:
        raise InputError("ddpg-her: n_sampled_goal, learning_starts, gradient_steps and noise_std must be at least 0")
    if config.goal_selection not in GOALS:
        raise InputError(f"ddpg-her: goal_selection is one of {', '.join(GOALS)}, not {config.goal_selection!r}")


# ---------------------------------------------------------------- the model


class EpisodeSeeds(gym.Wrapper):
    """Resets training episode k with `train_seed(run seed, k)`, whatever seed the vec env passes."""

    def __init__(self, env: gym.Env, run_seed: int) -> None:
        super().__init__(env)
        self.run_seed = run_seed
        self.episode = 0  # the index of the episode the next reset starts

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=train_seed(self.run_seed, self.episode), options=options)
        self.episode += 1
        return obs, info


@dataclass
class Learner:
    """SB3's DDPG on the training env, the env's seed counter and the observation normaliser (or None)."""

    model: Any  # stable_baselines3.DDPG
    seeds: EpisodeSeeds
    norm: Any  # stable_baselines3's VecNormalize, or None


def build(config: DDPGHERConfig, reward: str, seed: int, budget: int, device: str = "cpu") -> Learner:
    """DDPG + HER as the config says, for a run of `budget` episodes; SB3 seeds python, numpy, torch and its
    action space with the run seed."""
    from stable_baselines3 import DDPG, HerReplayBuffer
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    seeds = EpisodeSeeds(fetch.make_env(reward), seed)
    venv: Any = DummyVecEnv([lambda: seeds])
    norm = None
    if config.normalise:
        venv = norm = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=NORM_CLIP, gamma=config.gamma, epsilon=NORM_EPS)
    noise = None
    if config.noise_std > 0:
        noise = NormalActionNoise(np.zeros(fetch.ACTION_DIM), np.full(fetch.ACTION_DIM, config.noise_std))
    model = DDPG(
        "MultiInputPolicy",
        venv,
        learning_rate=config.learning_rate,
        buffer_size=min(config.buffer_size, budget * fetch.EPISODE_STEPS),  # the same run, less memory
        learning_starts=config.learning_starts,
        batch_size=config.batch_size,
        tau=config.tau,
        gamma=config.gamma,
        # One episode per learn() call and no update inside it: train() below runs the rounds, so
        # evaluation points fall on any episode (the same calls as train_freq=(train_every, "episode")).
        train_freq=(1, "episode"),
        gradient_steps=0,
        action_noise=noise,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": config.n_sampled_goal, "goal_selection_strategy": config.goal_selection},
        policy_kwargs={"net_arch": [config.hidden] * config.layers},
        seed=seed,
        device=device,
        verbose=0,
    )
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's own logger would make a folder per learn()
    return Learner(model, seeds, norm)


class Greedy:
    """The deterministic policy as a Fetch controller: the actor's action for the normalised observation."""

    def __init__(self, learner: Learner) -> None:
        self.learner = learner

    def reset(self, obs: dict) -> None:
        pass

    def act(self, obs: dict) -> np.ndarray:
        norm = self.learner.norm
        action, _ = self.learner.model.predict(norm.normalize_obs(obs) if norm is not None else obs, deterministic=True)
        return np.asarray(action, dtype=np.float32)


# ---------------------------------------------------------------- checkpoints


ARRAYS = ("actions", "rewards", "dones", "timeouts", "ep_start", "ep_length")  # the replay buffer's per-transition arrays


def buffer_state(buffer: Any) -> dict[str, Any]:
    """The filled part of the HER buffer as tensors (infos stay out: compute_reward does not read them)."""
    n = buffer.buffer_size if buffer.full else buffer.pos
    state: dict[str, Any] = {k: torch.from_numpy(getattr(buffer, k)[:n]) for k in ARRAYS}
    for part in ("observations", "next_observations"):
        state |= {f"{part}.{k}": torch.from_numpy(v[:n]) for k, v in getattr(buffer, part).items()}
    return state | {"pos": buffer.pos, "full": buffer.full, "current_ep_start": torch.from_numpy(buffer._current_ep_start.copy())}


def load_buffer(buffer: Any, state: dict[str, Any]) -> None:
    n = len(state["actions"])
    for k in ARRAYS:
        getattr(buffer, k)[:n] = state[k].numpy()
    for part in ("observations", "next_observations"):
        for k, v in getattr(buffer, part).items():
            v[:n] = state[f"{part}.{k}"].numpy()
    buffer.pos, buffer.full = int(state["pos"]), bool(state["full"])
    buffer._current_ep_start[:] = state["current_ep_start"].numpy()


def rng_state(learner: Learner) -> dict[str, Any]:
    """Every RNG a run draws from: torch, numpy's global one (HER's goal sampling, the action noise), python's,
    and the action space's (warm-up actions)."""
    name, keys, pos, has_gauss, gauss = np.random.get_state(legacy=True)
    numpy = {"name": name, "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)), "pos": pos, "has_gauss": has_gauss, "gauss": gauss}
    space = learner.model.action_space.np_random.bit_generator.state
    return {"torch": torch.get_rng_state(), "numpy": numpy, "python": random.getstate(), "action_space": space}


def load_rng(learner: Learner, state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    random.setstate(state["python"])
    learner.model.action_space.np_random.bit_generator.state = state["action_space"]


@dataclass
class Progress:
    """The run's counters, saved in every checkpoint."""

    episodes: int = 0  # training episodes
    env_steps: int = 0
    updates: int = 0  # gradient steps
    wins: int = 0  # training episodes since the last evaluation point that ended in success
    played: int = 0  # training episodes since the last evaluation point
    critic_loss: float = 0.0  # summed over the update rounds since the last evaluation point
    actor_loss: float = 0.0
    rounds: int = 0  # update rounds since the last evaluation point


def save(ctx: RunContext, learner: Learner, p: Progress) -> None:
    model, norm = learner.model, learner.norm
    stats = (
        {k: {"mean": torch.from_numpy(r.mean), "var": torch.from_numpy(r.var), "count": r.count} for k, r in norm.obs_rms.items()}
        if norm
        else {}
    )
    ctx.checkpoint(
        {
            "algorithm": "ddpg-her",
            "progress": dataclasses.asdict(p),
            "policy": model.policy.state_dict(),
            "actor_optimizer": model.actor.optimizer.state_dict(),
            "critic_optimizer": model.critic.optimizer.state_dict(),
            "counters": {"num_timesteps": model.num_timesteps, "n_updates": model._n_updates, "episode_num": model._episode_num},
            "buffer": buffer_state(model.replay_buffer),
            "obs_rms": stats,
            "rng": rng_state(learner),
        }
    )


def restore(learner: Learner, state: dict[str, Any]) -> Progress:
    """The learner as the checkpoint left it, its env reset to the next training episode as an
    uninterrupted run's vec env had auto-reset it (the normaliser not updated twice)."""
    model, norm = learner.model, learner.norm
    model.policy.load_state_dict(state["policy"])
    model.actor.optimizer.load_state_dict(state["actor_optimizer"])
    model.critic.optimizer.load_state_dict(state["critic_optimizer"])
    c = state["counters"]
    model.num_timesteps, model._n_updates, model._episode_num = int(c["num_timesteps"]), int(c["n_updates"]), int(c["episode_num"])
    load_buffer(model.replay_buffer, state["buffer"])
    p = Progress(**state["progress"])
    learner.seeds.episode = p.episodes
    if norm is not None:
        for k, r in norm.obs_rms.items():
            saved = state["obs_rms"][k]
            r.mean, r.var, r.count = saved["mean"].numpy().copy(), saved["var"].numpy().copy(), float(saved["count"])
        norm.training = False  # this reset was counted in the statistics before the checkpoint
    model._last_obs = model.env.reset()
    model._last_episode_starts = np.ones((1,), dtype=bool)
    if norm is not None:
        norm.training = True
        model._last_original_obs = norm.get_original_obs()
    load_rng(learner, state["rng"])
    return p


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


def train_episode(learner: Learner, config: DDPGHERConfig, p: Progress) -> None:
    """One explored training episode into the buffer, then an update round when one is due: every
    `train_every` episodes once past `learning_starts` steps, as SB3's learn() would with
    train_freq=(train_every, "episode") and gradient_steps."""
    model = learner.model
    model.learn(total_timesteps=fetch.EPISODE_STEPS, reset_num_timesteps=False)  # exactly one episode: 50 steps, no early end
    p.episodes, p.env_steps = p.episodes + 1, int(model.num_timesteps)
    p.played += 1
    p.wins += bool(model.ep_success_buffer and model.ep_success_buffer[-1])
    if p.episodes % config.train_every == 0 and model.num_timesteps > config.learning_starts and config.gradient_steps > 0:
        model.train(gradient_steps=config.gradient_steps, batch_size=config.batch_size)
        logged = model.logger.name_to_value
        p.updates += config.gradient_steps
        p.critic_loss += float(logged["train/critic_loss"])
        p.actor_loss += float(logged["train/actor_loss"])
        p.rounds += 1


def train(ctx: RunContext) -> dict[str, Any]:
    config = ctx.config
    learner = build(config, ctx.spec.reward, ctx.spec.seed, ctx.budget, ctx.device)
    model = learner.model
    env = fetch.make_env(ctx.spec.reward)  # evaluation's own env: the training env stays mid-run

    def point() -> float:
        success, ret = evaluate(ctx, env, learner, p)
        rounds = p.rounds or None
        ctx.log(
            episode=p.episodes,
            env_step=p.env_steps,
            success_rate=success,
            eval_return=ret,
            train_success=p.wins / p.played if p.played else None,
            critic_loss=p.critic_loss / rounds if rounds else None,
            actor_loss=p.actor_loss / rounds if rounds else None,
            updates=p.updates,
        )
        p.wins = p.played = p.rounds = 0
        p.critic_loss = p.actor_loss = 0.0
        return success

    if ctx.resume is not None:
        p = restore(learner, ctx.resume)
        success = None
    else:
        p = Progress()
        success = point()  # episode 0: the untrained policy
    while p.episodes < ctx.budget:
        train_episode(learner, config, p)
        ctx.tick(p.episodes)
        if p.episodes % ctx.eval_every == 0 or p.episodes == ctx.budget:
            success = point()
            save(ctx, learner, p)
    if success is None:  # resumed from the last checkpoint: nothing left to train
        success = float(ctx.metrics.rows[-1]["success_rate"])
    env.close()
    model.env.close()
    return {"episodes": p.episodes, "env_steps": p.env_steps, "success_rate": success, "updates": p.updates}


DDPG_HER = Algorithm(
    name="ddpg-her",
    envs={fetch.FAMILY: ("sparse", "dense")},
    config=DDPGHERConfig,
    train=train,
    budget_units=("episodes",),
    default_budget=20000,  # the thesis's e2e budget
    default_eval_every=100,
    default_eval_episodes=100,
    description="end-to-end RL from the env's reward: DDPG with hindsight experience replay (SB3, future, k=4)",
    validate=validate,
    resumable=True,
)
