"""The Hogwild advantage actor-critic of A3C (Mnih et al. 2016; thesis 3.1): the library of algorithms/a3c.py
(Mario), algorithms/icm.py (A3C with a curiosity bonus) and algorithms/temporal_cortex.py; each supplies a `Problem`.

`workers` spawned processes each play their own env with a local copy of the shared network, and every `n_steps`
push the gradient of their n-step actor-critic loss (GAE advantages, entropy bonus, clipped gradient norm) into the
shared parameters through one shared Adam whose moments and step counts live in shared memory too. The run's own
process is the evaluation worker: whenever the shared step counter passes a multiple of the evaluation interval, the
worker that passed it sends a copy of the weights, which the run evaluates while training goes on. With `workers=1`
a run is deterministic (same spec and seed, same numbers); with more it is not, as Hogwild's interleaving of
updates depends on the OS scheduler.
"""

from __future__ import annotations

import os
import queue
import traceback
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

import numpy as np
import torch
import torch.multiprocessing as mp
from torch import nn
from torch.nn import functional as F

from algorithms.hogwild_rows import collect, means
from algorithms.hogwild_state import Resume, restore, snapshot, weights
from harness.plugin import NULL_ROLLOUT, InputError, Resources, RunContext, RunSpec, exit_with_parent

POLL_S = 0.25  # how often the evaluation worker looks at the training workers' health

State = tuple[torch.Tensor, torch.Tensor]  # the LSTM's (h, c)


@dataclass(frozen=True)
class ActorCriticConfig:
    """The actor-critic's settings; a plugin's config extends it (A3C's defaults)."""

    workers: int = 2  # Hogwild training processes (1: a deterministic run)
    lr: float = 1e-4  # the shared Adam's learning rate
    gamma: float = 0.9  # discount per agent step
    gae_lambda: float = 1.0  # GAE's lambda (1: n-step returns minus the values)
    entropy_coef: float = 0.01  # weight of the entropy bonus
    value_coef: float = 0.5  # weight of the value loss
    n_steps: int = 50  # agent steps per update (fewer when the episode ends first)
    max_grad_norm: float = 40.0  # each update's gradient norm is clipped to this


MAX_WORKERS = 64  # Hogwild workers in one run: more is a typo, not a machine


def resources(spec: RunSpec, config: ActorCriticConfig) -> Resources:
    """`Algorithm.resources` of a Hogwild run: its `workers` training processes, and the run's own process,
    which evaluates a snapshot at each evaluation point while the workers go on training (between points it
    only waits on their queue); each of them computes on the GPU under `--device cuda`."""
    return Resources(cpus=config.workers + 1, gpus=1.0)


def check_actor_critic(config: ActorCriticConfig, owner: str) -> None:
    """One sentence for settings that would make the run meaningless, diverge at once or spawn without end."""
    if not 1 <= config.workers <= MAX_WORKERS or config.n_steps < 1:
        raise InputError(f"workers of {owner} must lie in 1..{MAX_WORKERS} and n_steps be at least 1")
    if config.lr <= 0 or config.max_grad_norm <= 0 or config.entropy_coef < 0 or config.value_coef < 0:
        raise InputError(f"lr and max_grad_norm of {owner} must be above 0, entropy_coef and value_coef at least 0")
    if not 0 < config.gamma <= 1 or not 0 <= config.gae_lambda <= 1:
        raise InputError(f"gamma of {owner} must lie in (0, 1] and gae_lambda in [0, 1]")


C = TypeVar("C", bound=ActorCriticConfig)


class RecurrentActorCritic(nn.Module):
    """encoder -> LSTMCell(features, hidden) -> policy logits over `n_actions` and a value (one trunk
    for both, as GAE suggests). The caller builds the encoder before the LSTM, policy and value layers."""

    def __init__(self, encoder: nn.Module, features: int, n_actions: int, hidden: int) -> None:
        super().__init__()
        self.encoder = encoder
        self.lstm = nn.LSTMCell(features, hidden)
        self.policy = nn.Linear(hidden, n_actions)
        self.value = nn.Linear(hidden, 1)
        self.hidden = hidden

    def initial_state(self, batch: int = 1) -> State:
        device = self.value.weight.device
        return torch.zeros(batch, self.hidden, device=device), torch.zeros(batch, self.hidden, device=device)

    def forward(self, x: torch.Tensor, state: State) -> tuple[torch.Tensor, torch.Tensor, State]:
        h, c = self.lstm(self.encoder(x), state)
        return self.policy(h), self.value(h).squeeze(-1), (h, c)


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


def advantages(rewards: torch.Tensor, values: torch.Tensor, bootstrap: float, gamma: float, lam: float) -> torch.Tensor:
    """Generalised advantage estimates for one segment (bootstrap = V of the state after it, 0 at
    the episode's end). With lam = 1 they are the n-step returns minus the values."""
    adv = torch.zeros_like(rewards)
    running: float | torch.Tensor = 0.0
    next_value: float | torch.Tensor = bootstrap
    for t in reversed(range(len(rewards))):
        delta = rewards[t] + gamma * next_value - values[t]
        running = delta + gamma * lam * running
        adv[t], next_value = running, values[t]
    return adv


def actor_critic_loss(
    logits: torch.Tensor, values: torch.Tensor, actions: torch.Tensor, adv: torch.Tensor, config: ActorCriticConfig
) -> tuple[torch.Tensor, dict[str, float]]:
    """Policy gradient with GAE advantages + value regression - entropy bonus, summed over the segment as in A3C."""
    logp = F.log_softmax(logits, -1)
    entropy = -(logp.exp() * logp).sum(-1)
    policy = -(logp.gather(1, actions[:, None]).squeeze(1) * adv.detach()).sum()
    value = 0.5 * (adv.detach() + values.detach() - values).pow(2).sum()
    loss = policy + config.value_coef * value - config.entropy_coef * entropy.sum()
    return loss, {"loss_policy": policy.item(), "loss_value": value.item(), "entropy": entropy.mean().item()}


class BonusSegment(Protocol):
    """The bonus's one pass over a segment's frames (n + 1 of them for n transitions)."""

    @property
    def rewards(self) -> torch.Tensor: ...  # (n,), detached
    def loss(self, policy_loss: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]: ...


class Bonus(Protocol):
    """An exploration bonus trained with the policy (ICM): its module lives in shared memory."""

    @property
    def module(self) -> nn.Module: ...
    def segment(self, frames: torch.Tensor, actions: torch.Tensor) -> BonusSegment: ...  # frames (n + 1, ...), actions (n,)
    def replace_extrinsic(self) -> bool: ...  # True: the bonus replaces the env's reward instead of adding to it
    def clip_apart(self) -> bool: ...  # True: its gradient norm is clipped apart from the policy's (Pathak et al.)


@dataclass
class Problem(ABC, Generic[C]):
    """What the Hogwild loop trains: built again in every worker process (so it must pickle)."""

    reward: str
    config: C
    bonus: Callable[[], Bonus] | None = None  # module-level or functools.partial: it must pickle
    device: str = "cpu"  # where workers and evaluation compute; shared weights and Adam state stay in CPU shared memory

    def make_bonus(self) -> Bonus | None:
        return self.bonus() if self.bonus is not None else None

    def first_reset_seed(self, run_seed: int, rank: int) -> int:
        """The seed of a training worker's first env reset: its rank (the env's own seeding, if any, makes
        each worker's stream of episodes from it); a problem whose env draws its start states overrides it."""
        return rank

    # The env's side: make_env, a fresh env (gymnasium's API; a training worker calls
    # reset(seed=first_reset_seed(...)) first, then reset(); evaluation seeds every episode); make_model, a fresh
    # network (the shared one is built after torch.manual_seed(run seed)); inputs, an observation as the model's
    # batch-1 input on the problem's device; finished, the figures of a finished episode (sent by the worker);
    # train_figures, the learning curve's figures of the training episodes since the last row.
    @abstractmethod
    def make_env(self) -> Any: ...
    @abstractmethod
    def make_model(self) -> RecurrentActorCritic: ...
    @abstractmethod
    def inputs(self, obs: Any) -> torch.Tensor: ...
    @abstractmethod
    def finished(self, info: dict[str, Any], steps: int, ret: float) -> dict[str, Any]: ...
    @abstractmethod
    def train_figures(self, episodes: list[dict[str, Any]]) -> dict[str, float]: ...

    def schedule(self, spec: RunSpec) -> tuple[int, int]:
        """(budget, evaluation interval) in agent steps, the unit of the shared counter."""
        _, budget = spec.budget
        assert budget is not None, "the spec is resolved"
        return budget, spec.eval_every or budget

    # What `evaluate` reports and records (a problem with its own evaluation needs none of them): summarise:
    # the evaluation figures from its episodes' `finished` figures; record_view, before a recorded step: what
    # the agent saw to choose (nothing here); record_step, after it: its figures, then the recording's next
    # step; record_outcome: the episode's outcome (here its return, `finished`'s "ret", and the bonus's).
    def summarise(self, episodes: list[dict[str, Any]]) -> dict[str, float]:
        return means(episodes)

    def record_view(self, rec: Any, env: Any, obs: Any) -> None: ...

    def record_step(self, rec: Any, info: dict[str, Any], action: int, reward_ext: float, reward_int: float) -> None:
        rec.scalar("reward_ext", reward_ext)
        rec.scalar("reward_int", reward_int)
        rec.scalar("action", action)
        rec.next()

    def record_outcome(self, rec: Any, episode: dict[str, Any], reward_int: float) -> None:
        rec.outcome(return_ext=episode["ret"], return_int=reward_int)


def bootstrap(model: RecurrentActorCritic, x: torch.Tensor, state: State, terminated: bool) -> float:
    """The value a segment's returns bootstrap from: 0 after a termination; V(s_T) of the state it ended
    in otherwise, whether cut by `n_steps` or truncated (Gymnasium's terminated/truncated: a time limit
    or a stall is not the end of the task, so the state still has a value)."""
    if terminated:
        return 0.0
    with torch.no_grad():
        return float(model(x, state)[1])


def clip_gradients(modules: list[nn.Module], apart: bool, max_norm: float) -> None:
    """Clip the gradient norm of each module to `max_norm` on its own (`apart`: the policy and the bonus, as
    Pathak et al. do), or of all of them together."""
    groups = [list(m.parameters()) for m in modules] if apart else [[p for m in modules for p in m.parameters()]]
    for group in groups:
        nn.utils.clip_grad_norm_(group, max_norm)


def sync_grads(local: nn.Module, shared: nn.Module) -> None:
    for lp, sp in zip(local.parameters(), shared.parameters(), strict=True):
        sp._grad = lp.grad if lp.grad is None or lp.grad.device == sp.device else lp.grad.to(sp.device)


@dataclass
class Shared:
    """The objects every worker process gets (all shared memory or multiprocessing primitives)."""

    model: RecurrentActorCritic
    bonus: Bonus | None
    optimizer: SharedAdam
    counter: Any  # mp.Value: agent steps taken by all workers
    stop: Any  # mp.Event
    messages: Any  # mp.Queue to the evaluation worker


def module_of(bonus: Bonus | None) -> nn.Module | None:
    return None if bonus is None else bonus.module


def worker(rank: int, seed: int, problem: Problem[Any], shared: Shared, budget: int, every: int, parent: int, stream: int) -> None:
    """One Hogwild training worker: it reports episodes, losses, snapshots and errors on the queue, and it ends
    with the run's process (`parent`), even when that one is killed. `stream` is its rank in a fresh run; a
    resumed run's workers take new ones (rank + workers x resumes), so no episode stream or sampling repeats."""
    exit_with_parent(parent, poll_s=POLL_S)
    try:
        torch.set_num_threads(1)
        torch.manual_seed(seed * 1_000 + stream)
        _train_worker(rank, seed, problem, shared, budget, every, stream)
        shared.messages.put(("exit", rank, 0, None))
    except Exception:
        shared.messages.put(("error", rank, 0, traceback.format_exc()))
        raise SystemExit(1) from None


def _train_worker(rank: int, seed: int, problem: Problem[Any], shared: Shared, budget: int, every: int, stream: int) -> None:
    config, dev = problem.config, problem.device
    env, local, bonus = problem.make_env(), problem.make_model().to(dev), problem.make_bonus()
    pairs: list[tuple[nn.Module, nn.Module]] = [(local, shared.model)]  # (local, shared): the policy's, the bonus's
    if bonus is not None and shared.bonus is not None:
        pairs.append((bonus.module.to(dev), shared.bonus.module))
    obs, _ = env.reset(seed=problem.first_reset_seed(seed, stream))  # this worker's stream; the policy's sampling varies too
    x, state = problem.inputs(obs), local.initial_state()  # each observation is turned into network input once
    ep_steps, ep_ret, ep_int = 0, 0.0, 0.0
    while not shared.stop.is_set():
        with shared.counter.get_lock():
            left = budget - shared.counter.value
        if left <= 0:
            return
        for mine, theirs in pairs:
            mine.load_state_dict(theirs.state_dict())
        state = (state[0].detach(), state[1].detach())
        segment, done = [], False  # (input, logits, value, action, reward) per step
        for _ in range(min(config.n_steps, left)):
            logits, value, state = local(x, state)
            action = int(torch.multinomial(F.softmax(logits, -1), 1).item())
            obs, reward, terminated, truncated, info = env.step(action)
            segment.append((x, logits, value, action, float(reward)))
            x = problem.inputs(obs)
            ep_ret += float(reward)
            if done := bool(terminated or truncated):
                break
        terminated = bool(terminated)  # a segment that ends by truncation or n_steps bootstraps from V(s_T)
        seg_obs, logits_l, values_l, actions, rewards = zip(*segment, strict=True)
        steps = len(actions)
        ep_steps += steps
        acts, r = torch.tensor(actions, device=dev), torch.tensor(rewards, device=dev)
        if bonus is not None:  # s_t+1 of each step is s_t of the next: the segment's inputs, then x (its last next input)
            curious = bonus.segment(torch.cat((*seg_obs, x)), acts)
            r_int = curious.rewards
            ep_int += float(r_int.sum())
            r = r_int if bonus.replace_extrinsic() else r + r_int
        values = torch.cat(values_l)
        adv = advantages(r, values.detach(), bootstrap(local, x, state, terminated), config.gamma, config.gae_lambda)
        loss, stats = actor_critic_loss(torch.cat(logits_l), values, acts, adv, config)
        if bonus is not None:
            loss, extra = curious.loss(loss)
            stats.update(extra)
        shared.optimizer.zero_grad()
        for mine, _ in pairs:
            mine.zero_grad()
        loss.backward()
        clip_gradients([mine for mine, _ in pairs], bonus is not None and bonus.clip_apart(), config.max_grad_norm)
        for mine, theirs in pairs:
            sync_grads(mine, theirs)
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
            shared.messages.put(("snapshot", rank, after, snapshot(shared.model, module_of(shared.bonus), shared.optimizer)))


def hogwild(
    ctx: RunContext, problem: Problem[Any], resume: Resume | None = None
) -> Iterator[tuple[int, int, dict[str, Any], dict[str, float]]]:
    """Train with `problem.config.workers` Hogwild workers until the step budget is spent.

    Yields (env_step, training episodes, snapshot, training figures since the last snapshot) at step 0,
    each time the shared counter passes a multiple of the evaluation interval, and at the end; a snapshot
    holds the weights and the shared Adam's state. With `resume` (a checkpoint of an evaluation point)
    training continues from its weights, Adam state and counters, and the first row is the next point's.
    A worker that raises or dies stops the run within POLL_S seconds with its error."""
    config, spec = problem.config, ctx.spec
    budget, every = problem.schedule(spec)
    torch.manual_seed(spec.seed)
    model, bonus = problem.make_model().share_memory(), problem.make_bonus()
    if bonus is not None:
        bonus.module.share_memory()
    params = list(model.parameters()) + (list(bonus.module.parameters()) if bonus is not None else [])
    mpctx = mp.get_context("spawn")
    shared = Shared(model, bonus, SharedAdam(params, config.lr), mpctx.Value("q", 0), mpctx.Event(), mpctx.Queue())
    if resume is not None:
        restore(model, module_of(bonus), shared.optimizer, resume.state)
        shared.counter.value = resume.step
    streams = config.workers * (resume.streams if resume is not None else 0)
    procs = [
        mpctx.Process(
            target=worker,
            args=(r, spec.seed, problem, shared, budget, every, os.getpid(), streams + r),
            name=f"a3c-worker-{r}",
            daemon=True,
        )
        for r in range(config.workers)
    ]
    initial = snapshot(model, module_of(bonus), shared.optimizer)  # before any worker can update the shared weights
    for p in procs:
        p.start()
    try:
        if resume is None:
            yield 0, 0, weights(initial), {}

        def get() -> tuple[str, int, int, Any]:
            while True:
                # the counter's unit -> the spec's budget unit (the cortex counts decisions, its budget is episodes)
                ctx.tick(int(shared.counter.value) * ctx.budget // budget)
                try:
                    return shared.messages.get(timeout=POLL_S)
                except queue.Empty:
                    _check_alive(procs, exited)

        exited: set[int] = set()
        start = (resume.step, resume.episodes) if resume is not None else (0, 0)
        for step, finished, body, figures in collect(get, exited, len(procs), budget, problem, start):
            yield step, finished, weights(body), figures
    finally:
        shared.stop.set()
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join(timeout=5)


def _check_alive(procs: list[Any], exited: set[int]) -> None:
    for rank, p in enumerate(procs):
        if rank not in exited and p.exitcode is not None:
            how = f"was killed by signal {-p.exitcode}" if p.exitcode < 0 else f"exited with code {p.exitcode}"
            raise RuntimeError(f"A3C worker {rank} {how} before finishing")


def evaluate(
    problem: Problem[Any], env: Any, saved: dict[str, Any], seed: int, episodes: int, record: Callable[[int], Any] | None = None
) -> dict[str, float]:
    """Play `episodes` episodes of the weights `saved` with actions sampled from the policy (in a
    deterministic env a greedy policy would play one episode `episodes` times). `record(e)`
    (ctx.rollout) gives episode e's recorder: the problem's record_* hooks only read, so the sampled
    actions, from their own generator, are the same recorded or not."""
    dev, model = problem.device, problem.make_model().to(problem.device)
    model.load_state_dict(saved["model"])
    bonus = problem.make_bonus()
    if bonus is not None:
        bonus.module.to(dev).load_state_dict(saved["bonus"])
    played, intrinsic = [], []
    with torch.inference_mode():
        for e in range(episodes):
            gen = torch.Generator().manual_seed(seed * 1_000 + e)
            with record(e) if record is not None else NULL_ROLLOUT as rec:
                obs, _ = env.reset(seed=seed * 1_000 + e)  # (Mario's emulator draws nothing from it)
                state, steps, ret, r_int, done = model.initial_state(), 0, 0.0, 0.0, False
                x = problem.inputs(obs)
                while not done:
                    logits, _, state = model(x, state)
                    action = int(torch.multinomial(F.softmax(logits, -1).cpu(), 1, generator=gen).item())
                    if rec.active:
                        problem.record_view(rec, env, obs)
                    obs, reward, terminated, truncated, info = env.step(action)
                    x_next = problem.inputs(obs)
                    step_int = 0.0
                    if bonus is not None:
                        step_int = float(bonus.segment(torch.cat((x, x_next)), torch.tensor([action], device=dev)).rewards.sum())
                    r_int += step_int
                    steps, ret, done = steps + 1, ret + float(reward), terminated or truncated
                    if rec.active:
                        problem.record_step(rec, info, action, float(reward), step_int)
                    x = x_next
                played.append(problem.finished(info, steps, ret))
                problem.record_outcome(rec, played[-1], r_int)
            intrinsic.append(r_int)
    figures = problem.summarise(played)
    if bonus is not None:
        figures["return_int"] = float(np.mean(intrinsic))
    return figures
