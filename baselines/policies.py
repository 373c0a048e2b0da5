"""Reference policies, registered as plugins: the scripted expert and uniform random actions.

They train for zero steps: their whole budget is played on evaluation seeds, so their success rate
(Fetch, MountainCar), return (CartPole) or progress through the level (Mario, where random is the yardstick every curiosity claim
is judged against: docs/design.md, "Mario protocol (Fig. 11)") is what the learners are read against.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.envs import classic, fetch, mario
from harness.plugin import Algorithm, RunContext, eval_seed, one_process

FETCH = {fetch.FAMILY: ("sparse", "dense")}
GOAL_TASKS = {family: tuple(ids) for family, ids in fetch.GOAL_ENV_IDS.items() if family != fetch.FAMILY}  # FetchReach, FetchPush
MARIO = {mario.FAMILY: mario.REWARDS}
CLASSIC = {family: spec.rewards for family, spec in classic.SPECS.items()}


@dataclass(frozen=True)
class NoConfig:
    """Reference policies have no knobs."""


def play(ctx: RunContext, controller: fetch.Controller) -> dict:
    """Play the budget (episodes, or whole episodes until the steps are spent) on evaluation seeds.

    Each metrics row holds the running success rate and mean return over the episodes so far.
    """
    env = fetch.make_goal_env(ctx.spec.env, ctx.spec.reward)
    unit, budget = ctx.spec.budget[0], ctx.budget
    every = ctx.spec.eval_every or budget
    episodes = steps = successes = 0
    total_return = 0.0
    used = 0  # budget used so far, in the budget's unit
    next_log = every
    block = (0, 0)  # episodes and env steps at the start of the block the next metrics row reports
    while used < budget:
        # The first episodes of each block between metrics rows are recorded, stamped at its start.
        seed = eval_seed(ctx.spec.seed, episodes)
        with ctx.rollout(episodes - block[0], episode=block[0], env_step=block[1], note=f"eval seed {seed}") as rec:
            ep = fetch.rollout(env, controller, seed, record=rec)
        episodes, steps = episodes + 1, steps + ep.steps
        successes += ep.success
        total_return += ep.ret
        used = episodes if unit == "episodes" else steps
        ctx.tick(used)
        if used >= min(next_log, budget):
            ctx.log(episode=episodes, env_step=steps, success_rate=successes / episodes, return_mean=total_return / episodes)
            next_log = (used // every + 1) * every
            block = (episodes, steps)
    env.close()
    return {"episodes": episodes, "env_steps": steps, "success_rate": successes / episodes, "return_mean": total_return / episodes}


def play_random(ctx: RunContext, env: Any, n_actions: int, finished: Callable, summarise: Callable) -> dict:
    """Uniformly random discrete actions for the budget, each episode from its own evaluation seed; each
    metrics row holds `summarise` of the episodes so far (`finished(info, steps, return)` makes one)."""
    rng = np.random.default_rng(ctx.spec.seed)
    unit, budget = ctx.spec.budget[0], ctx.budget
    every = ctx.spec.eval_every or budget
    played: list[Any] = []
    steps, next_log = 0, every
    while (used := len(played) if unit == "episodes" else steps) < budget:
        env.reset(seed=eval_seed(ctx.spec.seed, len(played)))
        done, n, ret, info = False, 0, 0.0, dict[str, object]()
        while not done:
            _, reward, terminated, truncated, info = env.step(int(rng.integers(n_actions)))
            n, ret, done = n + 1, ret + float(reward), terminated or truncated
        played.append(finished(info, n, ret))
        steps += n
        used = len(played) if unit == "episodes" else steps
        ctx.tick(used)
        if used >= min(next_log, budget):
            ctx.log(episode=len(played), env_step=steps, **summarise(played))
            next_log = (used // every + 1) * every
    env.close()
    return {"episodes": len(played), "env_steps": steps, **summarise(played)}


def play_mario(ctx: RunContext) -> dict:
    """Uniformly random buttons (one of the 7 SIMPLE_MOVEMENT actions per agent step) on Mario."""
    return play_random(ctx, mario.make_env(ctx.spec.reward), mario.N_ACTIONS, mario.finished, mario.summarise)


def play_classic(ctx: RunContext) -> dict:
    """Uniformly random actions on CartPole or MountainCar."""
    family = ctx.spec.env
    env = classic.make_env(family, ctx.spec.reward)
    return play_random(ctx, env, classic.SPECS[family].n_actions, classic.finished, lambda e: classic.summarise(family, e))


def _play(make: Callable[[RunContext], fetch.Controller]) -> Callable[[RunContext], dict]:
    def run(ctx: RunContext) -> dict:
        if ctx.spec.env == mario.FAMILY:
            return play_mario(ctx)
        return play_classic(ctx) if ctx.spec.env in classic.SPECS else play(ctx, make(ctx))

    return run


def _reference(name: str, make: Callable[[RunContext], fetch.Controller], description: str, envs: dict = FETCH) -> Algorithm:
    return Algorithm(
        name=name,
        envs=envs,
        config=NoConfig,
        train=_play(make),
        budget_units=("episodes", "steps"),
        default_budget=100,
        default_eval_every=10,
        description=description,
        resources=one_process,
    )


EXPERT = _reference("expert", lambda ctx: fetch.expert(), "the thesis author's scripted pick-and-place controller")
RANDOM = _reference(
    "random",
    lambda ctx: fetch.RandomController(np.random.default_rng(ctx.spec.seed)),
    "uniform random actions (any Fetch task: in [-1, 1]; Mario: one of the 7 button sets; CartPole, MountainCar: one of theirs)",
    envs={**FETCH, **GOAL_TASKS, **MARIO, **CLASSIC},
)
