"""A3C (Mnih et al. 2016) as thesis 3.1 builds it, on Super Mario Bros 1-1; plugin `a3c`.

Hogwild: `workers` spawned processes each play their own emulator with a local copy of the shared
network, and every `n_steps` push the gradient of their n-step actor-critic loss (GAE advantages,
entropy bonus, clipped gradient norm) into the shared parameters through one shared Adam whose
moments and step counts live in shared memory too. The run's own process is the evaluation worker:
whenever the shared step counter passes a multiple of `eval_every`, the worker that passed it sends
a copy of the weights, which is played for `eval_episodes` episodes while training goes on.

With `workers=1` a run is deterministic (same spec and seed, same numbers); with more it is not,
as Hogwild's interleaving of updates depends on the OS scheduler.

The machinery (`SharedAdam`, `advantages`, `actor_critic_loss`, `hogwild`) is shared with the
curiosity module (algorithms/icm.py) and the temporal cortex: a plugin supplies a `Problem`.
"""

from __future__ import annotations

import io
import os
import queue
import traceback
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np
import torch
import torch.multiprocessing as mp
from torch import nn
from torch.nn import functional as F

from harness.envs import mario
from harness.errors import InputError
from harness.lifetime import exit_with_parent
from harness.plugin import Algorithm, RunContext, eval_seed
from harness.telemetry import NULL_ROLLOUT

POLL_S = 0.25  # how often the evaluation worker looks at the training workers' health


@dataclass(frozen=True)
class A3CConfig:
    workers: int = 2
    lr: float = 1e-4
    gamma: float = 0.9
    gae_lambda: float = 1.0
    entropy_coef: float = 0.01
    value_coef: float = 0.5
    n_steps: int = 50
    max_grad_norm: float = 40.0
    frame_skip: int = 4
    frame_stack: int = 4
    stall_steps: int = 400


def check_config(config: A3CConfig) -> None:
    """One sentence for values that would make the run meaningless or hang."""
    for key in ("workers", "n_steps", "frame_skip", "frame_stack"):
        if getattr(config, key) < 1:
            raise InputError(f"{key} must be at least 1, not {getattr(config, key)}")
    if config.stall_steps < 0:
        raise InputError(f"stall_steps must be 0 (off) or more, not {config.stall_steps}")
    if not 0 < config.gamma <= 1 or not 0 <= config.gae_lambda <= 1:
        raise InputError("gamma must lie in (0, 1] and gae_lambda in [0, 1]")


def preprocess(config: A3CConfig) -> mario.Preprocess:
    return mario.Preprocess(frame_skip=config.frame_skip, frame_stack=config.frame_stack, stall_steps=config.stall_steps)


# ---------------------------------------------------------------- networks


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


class ActorCritic(nn.Module):
    """Encoder -> LSTM 256 -> policy logits and value (one trunk for both, as GAE suggests)."""

    def __init__(self, channels: int, n_actions: int, hidden: int = 256) -> None:
        super().__init__()
        self.encoder = Encoder(channels)
        self.lstm = nn.LSTMCell(Encoder.features(), hidden)
        self.policy = nn.Linear(hidden, n_actions)
        self.value = nn.Linear(hidden, 1)
        self.hidden = hidden

    def initial_state(self, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        device = self.value.weight.device
        return torch.zeros(batch, self.hidden, device=device), torch.zeros(batch, self.hidden, device=device)

    def forward(self, obs: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor]):
        h, c = self.lstm(self.encoder(obs), state)
        return self.policy(h), self.value(h).squeeze(-1), (h, c)


def frames(obs: np.ndarray, device: str = "cpu") -> torch.Tensor:
    """A stacked uint8 observation as the network's (1, stack, 84, 84) float input in [0, 1]."""
    return torch.from_numpy(np.asarray(obs)).unsqueeze(0).to(device).float().div_(255.0)


# ---------------------------------------------------------------- shared optimiser


class SharedAdam(torch.optim.Adam):
    """Adam whose state is created at once and placed in shared memory, step counts included, so
    every Hogwild worker updates the same moments and bias correction counts all their steps."""

    def __init__(self, params: Any, lr: float) -> None:
        super().__init__(params, lr=lr, foreach=False)
        for group in self.param_groups:
            for p in group["params"]:
                self.state[p] = {
                    "step": torch.zeros((), dtype=torch.float32).share_memory_(),
                    "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format).share_memory_(),
                    "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format).share_memory_(),
                }


# ---------------------------------------------------------------- losses


def advantages(rewards: torch.Tensor, values: torch.Tensor, bootstrap: float, gamma: float, lam: float) -> torch.Tensor:
    """Generalised advantage estimates for one segment (bootstrap = V of the state after it, 0 at
    the episode's end). With lam = 1 they are the n-step returns minus the values."""
    adv = torch.zeros_like(rewards)
    running, next_value = 0.0, bootstrap
    for t in reversed(range(len(rewards))):
        delta = rewards[t] + gamma * next_value - values[t]
        running = delta + gamma * lam * running
        adv[t], next_value = running, values[t]
    return adv


def actor_critic_loss(
    logits: torch.Tensor, values: torch.Tensor, actions: torch.Tensor, adv: torch.Tensor, config: A3CConfig
) -> tuple[torch.Tensor, dict[str, float]]:
    """Policy gradient with GAE advantages + value regression - entropy bonus, summed over the
    segment as in A3C."""
    logp = F.log_softmax(logits, -1)
    entropy = -(logp.exp() * logp).sum(-1)
    policy = -(logp.gather(1, actions[:, None]).squeeze(1) * adv.detach()).sum()
    value = 0.5 * (adv.detach() + values.detach() - values).pow(2).sum()
    loss = policy + config.value_coef * value - config.entropy_coef * entropy.sum()
    return loss, {"loss_policy": policy.item(), "loss_value": value.item(), "entropy": entropy.mean().item()}


# ---------------------------------------------------------------- the problem a plugin supplies


class Bonus(Protocol):
    """An exploration bonus trained with the policy (ICM): its module lives in shared memory."""

    module: nn.Module

    def rewards(self, obs: torch.Tensor, next_obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor: ...

    def loss(self, policy_loss: torch.Tensor, obs: torch.Tensor, next_obs: torch.Tensor, actions: torch.Tensor): ...

    def replace_extrinsic(self) -> bool: ...


@dataclass
class Problem:
    """What the Hogwild loop trains: built again in every worker process (so it must pickle)."""

    reward: str
    config: A3CConfig
    bonus: Callable[[], Bonus] | None = None  # module-level or functools.partial: it must pickle
    # Where workers and the evaluation worker compute; the shared weights and Adam state stay in
    # CPU shared memory (Hogwild), gradients are copied there.
    device: str = "cpu"

    def make_bonus(self) -> Bonus | None:
        return self.bonus() if self.bonus is not None else None

    def make_env(self) -> Any:
        return mario.make_env(self.reward, preprocess(self.config))

    def make_model(self) -> ActorCritic:
        return ActorCritic(self.config.frame_stack, mario.N_ACTIONS)

    # Hooks a problem on another env overrides (algorithms/temporal_cortex.py); Mario's are the defaults.

    def inputs(self, obs: Any) -> torch.Tensor:
        """An env observation as the model's batch-1 input, on the problem's device."""
        return frames(obs, self.device)

    def finished(self, info: dict[str, Any], steps: int, ret: float) -> dict[str, Any]:
        """The figures of one finished training episode (sent from the worker to the run)."""
        return asdict(mario.finished(info, steps, ret))

    def train_figures(self, episodes: list[dict[str, Any]]) -> dict[str, float]:
        """Training figures over the episodes finished since the last snapshot."""
        return _train_figures(episodes)

    def schedule(self, spec: Any) -> tuple[int, int]:
        """(budget, evaluation interval) in agent steps, the unit of the shared counter."""
        _, budget = spec.budget
        return budget, spec.eval_every or budget


def sync_grads(local: nn.Module, shared: nn.Module) -> None:
    for lp, sp in zip(local.parameters(), shared.parameters(), strict=True):
        sp._grad = lp.grad if lp.grad is None or lp.grad.device == sp.device else lp.grad.to(sp.device)


def snapshot(model: nn.Module, bonus: Bonus | None) -> bytes:
    """The weights as bytes: a queue would pass tensors as shared-memory handles, which die with
    the worker that sent them."""
    state = {"model": model.state_dict()}
    if bonus is not None:
        state["bonus"] = bonus.module.state_dict()
    buf = io.BytesIO()
    torch.save(state, buf)
    return buf.getvalue()


def weights(blob: bytes) -> dict[str, Any]:
    return torch.load(io.BytesIO(blob), weights_only=True)


@dataclass
class Shared:
    """The objects every worker process gets (all shared memory or multiprocessing primitives)."""

    model: ActorCritic
    bonus: Any
    optimizer: SharedAdam
    counter: Any  # mp.Value: agent steps taken by all workers
    stop: Any  # mp.Event
    messages: Any  # mp.Queue to the evaluation worker


def worker(rank: int, seed: int, problem: Problem, shared: Shared, budget: int, every: int, parent: int) -> None:
    """One Hogwild training worker; reports episodes, losses, snapshots and errors on the queue.
    It ends with the run's process (`parent`), even when that one is killed."""
    exit_with_parent(parent, poll_s=POLL_S)
    try:
        torch.set_num_threads(1)
        torch.manual_seed(seed * 1_000 + rank)
        _train_worker(rank, problem, shared, budget, every)
        shared.messages.put(("exit", rank, 0, None))
    except Exception:
        shared.messages.put(("error", rank, 0, traceback.format_exc()))
        raise SystemExit(1) from None


def _train_worker(rank: int, problem: Problem, shared: Shared, budget: int, every: int) -> None:
    config = problem.config
    dev = problem.device
    env, local = problem.make_env(), problem.make_model().to(dev)
    bonus = problem.make_bonus()
    if bonus is not None:
        bonus.module.to(dev)
        bonus.module.load_state_dict(shared.bonus.module.state_dict())
    obs, _ = env.reset(seed=rank)  # the emulator is deterministic; the policy's sampling is what varies
    x = problem.inputs(obs)  # each observation is turned into network input once
    state = local.initial_state()
    ep_steps, ep_ret, ep_int = 0, 0.0, 0.0
    while not shared.stop.is_set():
        with shared.counter.get_lock():
            left = budget - shared.counter.value
        if left <= 0:
            return
        local.load_state_dict(shared.model.state_dict())
        if bonus is not None:
            bonus.module.load_state_dict(shared.bonus.module.state_dict())
        state = (state[0].detach(), state[1].detach())
        seg_obs, seg_next, logits_l, values_l, actions, rewards = [], [], [], [], [], []
        done = False
        for _ in range(min(config.n_steps, left)):
            logits, value, state = local(x, state)
            action = int(torch.multinomial(F.softmax(logits, -1), 1).item())
            obs, reward, terminated, truncated, info = env.step(action)
            seg_obs.append(x)
            x = problem.inputs(obs)
            seg_next.append(x)
            logits_l.append(logits)
            values_l.append(value)
            actions.append(action)
            rewards.append(float(reward))
            ep_ret += float(reward)
            if terminated or truncated:
                done = True
                break
        steps = len(actions)
        ep_steps += steps
        acts = torch.tensor(actions, device=dev)
        r = torch.tensor(rewards, device=dev)
        obs_t, next_t = torch.cat(seg_obs), torch.cat(seg_next)
        if bonus is not None:
            r_int = bonus.rewards(obs_t, next_t, acts)
            ep_int += float(r_int.sum())
            r = r_int if bonus.replace_extrinsic() else r + r_int
        bootstrap = 0.0
        if not done:
            with torch.no_grad():
                bootstrap = float(local(x, state)[1])
        values = torch.cat(values_l)
        adv = advantages(r, values.detach(), bootstrap, config.gamma, config.gae_lambda)
        loss, stats = actor_critic_loss(torch.cat(logits_l), values, acts, adv, config)
        if bonus is not None:
            loss, extra = bonus.loss(loss, obs_t, next_t, acts)
            stats.update(extra)
        shared.optimizer.zero_grad()
        local.zero_grad()
        if bonus is not None:
            bonus.module.zero_grad()
        loss.backward()
        params = list(local.parameters()) + (list(bonus.module.parameters()) if bonus is not None else [])
        nn.utils.clip_grad_norm_(params, config.max_grad_norm)
        sync_grads(local, shared.model)
        if bonus is not None:
            sync_grads(bonus.module, shared.bonus.module)
        shared.optimizer.step()
        with shared.counter.get_lock():
            before = shared.counter.value
            shared.counter.value = after = before + steps
        shared.messages.put(("update", rank, after, stats))
        if done:
            figures = problem.finished(info, ep_steps, ep_ret)
            shared.messages.put(("episode", rank, after, {**figures, "return_int": ep_int} if bonus is not None else figures))
            obs, _ = env.reset()
            x = problem.inputs(obs)
            state, ep_steps, ep_ret, ep_int = local.initial_state(), 0, 0.0, 0.0
        if after // every > before // every or after >= budget:
            shared.messages.put(("snapshot", rank, after, snapshot(shared.model, shared.bonus)))


# ---------------------------------------------------------------- evaluation worker


def evaluate(
    problem: Problem, env: Any, state: dict[str, Any], seed: int, episodes: int, record: Callable[[int], Any] | None = None
) -> dict[str, float]:
    """Play `episodes` episodes with actions sampled from the policy (the emulator is
    deterministic, so a greedy policy would play one episode `episodes` times).

    `record(e)` (ctx.rollout) gives episode e's recorder: it only reads (frames, screen, info,
    rewards), so the sampled actions, from their own generator, are the same recorded or not."""
    dev = problem.device
    model = problem.make_model().to(dev)
    model.load_state_dict(state["model"])
    bonus = problem.make_bonus()
    if bonus is not None:
        bonus.module.to(dev).load_state_dict(state["bonus"])
    played, intrinsic = [], []
    with torch.inference_mode():
        for e in range(episodes):
            gen = torch.Generator().manual_seed(seed * 1_000 + e)
            with record(e) if record is not None else NULL_ROLLOUT as rec:
                obs, _ = env.reset()
                state, steps, ret, r_int, done = model.initial_state(), 0, 0.0, 0.0, False
                x = frames(obs, dev)
                while not done:
                    logits, _, state = model(x, state)
                    action = int(torch.multinomial(F.softmax(logits, -1).cpu(), 1, generator=gen).item())
                    if rec.active and rec.slot == 0:  # images of the first recorded episode only (size, time)
                        rec.image_stack("frames", obs, jpeg_quality=RECORD_JPEG)  # what the agent saw to choose
                        rec.image("screen", mario.screen(env), jpeg_quality=RECORD_JPEG)  # the screen it came from
                    obs, reward, terminated, truncated, info = env.step(action)
                    x_next = frames(obs, dev)
                    step_int = 0.0
                    if bonus is not None:
                        step_int = float(bonus.rewards(x, x_next, torch.tensor([action], device=dev)).sum())
                        r_int += step_int
                    steps, ret, done = steps + 1, ret + float(reward), terminated or truncated
                    if rec.active:
                        record_step(rec, info, action, float(reward), step_int)
                    x = x_next
                played.append(mario.finished(info, steps, ret))
                rec.outcome(progress_max=played[-1].progress, flag=float(played[-1].flag), return_ext=ret, return_int=r_int)
            intrinsic.append(r_int)
    figures = mario.summarise(played)
    if bonus is not None:
        figures["return_int"] = float(np.mean(intrinsic))
    return figures


RECORD_JPEG = 80  # recorded images: the screen about 20 KB instead of 184 KB raw


def record_step(rec: Any, info: dict, action: int, reward_ext: float, reward_int: float) -> None:
    """One evaluation step's figures in the recording (after the step: where it got to)."""
    rec.scalar("x_pos", info["x_pos"])
    rec.scalar("progress", info["progress"])
    rec.scalar("reward_ext", reward_ext)
    rec.scalar("reward_int", reward_int)
    rec.scalar("action", action)
    rec.next()


def _means(rows: list[dict[str, float]]) -> dict[str, float]:
    keys = {k for row in rows for k in row}
    return {k: float(np.mean([row[k] for row in rows if k in row])) for k in sorted(keys)}


def _train_figures(episodes: list[dict[str, Any]]) -> dict[str, float]:
    if not episodes:
        return {}
    return {
        "train_progress_mean": float(np.mean([e["progress"] for e in episodes])),
        "train_return_ext": float(np.mean([e["ret"] for e in episodes])),
        **({"train_return_int": float(np.mean([e["return_int"] for e in episodes]))} if "return_int" in episodes[0] else {}),
    }


def hogwild(ctx: RunContext, problem: Problem) -> Iterator[tuple[int, int, dict[str, Any], dict[str, float]]]:
    """Train with `problem.config.workers` Hogwild workers until the step budget is spent.

    Yields (env_step, training episodes, weights snapshot, training figures since the last
    snapshot) at step 0, each time the shared counter passes a multiple of eval_every, and at the
    end. A worker that raises or dies stops the run within POLL_S seconds with its error.
    """
    config, spec = problem.config, ctx.spec
    budget, every = problem.schedule(spec)
    torch.manual_seed(spec.seed)
    model, bonus = problem.make_model().share_memory(), problem.make_bonus()
    if bonus is not None:
        bonus.module.share_memory()
    params = list(model.parameters()) + (list(bonus.module.parameters()) if bonus is not None else [])
    mpctx = mp.get_context("spawn")
    shared = Shared(model, bonus, SharedAdam(params, config.lr), mpctx.Value("q", 0), mpctx.Event(), mpctx.Queue())
    procs = [
        mpctx.Process(target=worker, args=(r, spec.seed, problem, shared, budget, every, os.getpid()), name=f"a3c-worker-{r}", daemon=True)
        for r in range(config.workers)
    ]
    initial = snapshot(model, bonus)  # before any worker can update the shared weights
    for p in procs:
        p.start()
    try:
        yield 0, 0, weights(initial), {}

        def get() -> tuple[str, int, int, Any]:
            while True:
                try:
                    return shared.messages.get(timeout=POLL_S)
                except queue.Empty:
                    _check_alive(procs, exited)

        exited: set[int] = set()
        for step, finished, body, figures in collect(get, exited, len(procs), budget, problem):
            yield step, finished, weights(body), figures
    finally:
        shared.stop.set()
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join(timeout=5)


def collect(
    get: Callable[[], tuple[str, int, int, Any]], exited: set[int], workers: int, budget: int, problem: Problem
) -> Iterator[tuple[int, int, dict[str, Any], dict[str, float]]]:
    """The learning curve's rows from the workers' messages (kind, rank, shared step, body), until
    every worker has exited: (step, episodes so far, weights snapshot, training figures).

    Several workers may pass the budget (each ends the segment it started); the last row is the
    newest of their snapshots and waits until all have exited, so no episode or loss comes after
    it (a worker stops only once some worker's update has passed the budget and sent its snapshot)."""
    tally = Tally(problem)
    last = 0
    final: tuple[int, dict[str, Any]] | None = None
    while len(exited) < workers:
        kind, who, step, body = get()
        if kind == "error":
            # One line for the terminal; the worker's traceback is the cause, kept in failed.json.
            raise RuntimeError(f"A3C worker {who} failed: {body.strip().splitlines()[-1]}") from WorkerError(body)
        if kind == "exit":
            exited.add(who)
        elif kind in ("update", "episode"):
            tally.add(kind, step, body)
        elif kind == "snapshot" and step >= budget:
            if final is None or step > final[0]:
                final = (step, body)
        elif kind == "snapshot" and step > last:
            last = step
            yield step, tally.upto(step), body, tally.figures()
    if final is not None and final[0] > last:
        yield final[0], tally.upto(None), final[1], tally.figures()


class Tally:
    """Training figures for the rows of the learning curve, by the shared step count each episode
    and update was counted at: a row at step S has what was counted at or before S and had not been
    reported yet. Messages of different workers can arrive out of order; one that arrives after
    the row it belongs to goes into the next."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.pending: list[tuple[int, str, Any]] = []
        self.taken: list[tuple[int, str, Any]] = []
        self.finished = 0

    def add(self, kind: str, step: int, body: Any) -> None:
        self.pending.append((step, kind, body))

    def upto(self, step: int | None) -> int:
        """Take what was counted at or before `step` (everything when None); returns the episodes
        reported so far, this row included."""
        self.taken = [m for m in self.pending if step is None or m[0] <= step]
        self.pending = [m for m in self.pending if step is not None and m[0] > step]
        self.finished += sum(kind == "episode" for _, kind, _ in self.taken)
        return self.finished

    def figures(self) -> dict[str, float]:
        episodes = [body for _, kind, body in self.taken if kind == "episode"]
        losses = [body for _, kind, body in self.taken if kind == "update"]
        return {**self.problem.train_figures(episodes), **_means(losses)}


class WorkerError(Exception):
    """A training worker's traceback, as text (the exception itself stayed in its process)."""


def _check_alive(procs: list[Any], exited: set[int]) -> None:
    for rank, p in enumerate(procs):
        if rank not in exited and p.exitcode is not None:
            how = f"was killed by signal {-p.exitcode}" if p.exitcode < 0 else f"exited with code {p.exitcode}"
            raise RuntimeError(f"A3C worker {rank} {how} before finishing")


def train_with(ctx: RunContext, problem: Problem) -> dict[str, Any]:
    """The whole run: Hogwild training, an evaluation row at each snapshot, final weights saved."""
    from harness import checkpoint

    env = problem.make_env()
    figures: dict[str, float] = {}
    steps = episodes = 0
    point = 0
    state: dict[str, Any] = {}
    for steps, episodes, state, train in hogwild(ctx, problem):

        def record(e: int, steps: int = steps, episodes: int = episodes) -> Any:
            return ctx.rollout(e, episode=episodes, env_step=steps, note=f"evaluation episode {e}, actions sampled from the policy")

        figures = evaluate(problem, env, state, eval_seed(ctx.spec.seed, point), ctx.spec.eval_episodes or 1, record)
        ctx.log(episode=episodes, env_step=steps, **figures, **train)
        point += 1
    env.close()
    checkpoint.save(ctx.run_dir / checkpoint.CHECKPOINT, {"config": asdict(problem.config), **state})
    keep = ("progress_mean", "progress_max", "flag_rate", "return_ext", "return_int")
    return {"episodes": episodes, "env_steps": steps, **{k: figures[k] for k in keep if k in figures}}


def train(ctx: RunContext) -> dict[str, Any]:
    return train_with(ctx, Problem(ctx.spec.reward, ctx.config, device=ctx.device))


MARIO = {mario.FAMILY: mario.REWARDS}
A3C = Algorithm(
    name="a3c",
    envs=MARIO,
    config=A3CConfig,
    train=train,
    budget_units=("steps",),
    default_budget=20_000,
    default_eval_every=5_000,
    default_eval_episodes=3,
    description="A3C (Hogwild workers, shared Adam, GAE) on Super Mario Bros 1-1",
    validate=check_config,
)
