"""The temporal cortex (beyond the thesis, its ch. 5 and its author's `LSTM/` code); plugin `temporal-cortex`.

Instead of the hand-coded phase switching of the reactive schedules, a recurrent actor-critic learns
which frozen behaviour to fire, by reinforcement learning:

- behaviours: the approach / manipulate / retract heads and feature extractor of a finished
  `bc-separate-freeze` run, loaded frozen (never in an optimiser); `behaviours=PATH` names its
  checkpoint.pt or run folder, or, left empty, the run needs a bc-separate-freeze run of its seed at
  the `bc_*` budgets (`needs`): the runner runs that one first, into the same store, and every
  cortex run of that seed and those budgets uses it;
- sequencer: at each decision it sees the frozen features of the 28-value policy input (the
  representation the behaviours act on) and its own previous choice, and its LSTM picks one of the
  three behaviours; that head moves the gripper and the gripper command follows the chosen behaviour
  (fetch.GRIPPER);
- when it decides (`decide`):
  - `events` (default, the author's `LSTM/dense_reward.py` and `LSTM/no_rewards.py`): three decisions
    an episode, at its start and at the scripted phase detector's approach-exit and manipulate-exit
    events (fetch.phase_done); the chosen behaviour runs until the next event or the episode's end,
    and after the retract-exit event a scripted hold (no motion, gripper closed) runs to the end. So
    the "when" comes from the scripted detector and the network learns only "which". A decision
    whose phase would start after the episode ended runs no steps (the author's code makes it too).
    Reward per decision, the author's: `dense` +1 when that decision's phase reaches its exit before
    the episode ends, -1 otherwise, and for the third +1 on success, -1 otherwise; `sparse` -1, -1,
    then +10 on success, -1 otherwise. The env's own reward is not used;
  - `every`: a decision every `decide_every` env steps, rewarded with the env's reward under the
    spec's setting (sparse: -1/0 a step; dense: minus the block's distance to the goal) averaged over
    the decision's steps; no hold, no phase detector: the network must learn "when" too (it did not,
    at 800 episodes: it settled on always-retract);
- training: A3C's Hogwild advantage actor-critic, algorithms/hogwild.py (shared Adam, GAE, entropy
  bonus, the same workers, counter, snapshots and failure handling), through a `hogwild.Problem` whose
  env is the sequencer's view of Fetch; nothing of the loop is copied here.

Evaluation: greedy choices on the run's evaluation seeds; every evaluation point also records the
behaviour chosen at every step of its first episode (`sequences.json`, and `sequence` in metrics.csv).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from algorithms import bc_policy, hogwild, reactive_bc
from algorithms.bc_policy import Recorder
from algorithms.sequencer_env import (
    CHOICES,
    NAMES,
    SOURCE,
    SequencerEnv,
    agreement,
    checkpoint_path,
    load_behaviours,
    run_length,
    weights_sha256,
)
from harness.envs import fetch
from harness.envs.fetch import Phase
from harness.plugin import (
    CHECKPOINT,
    NULL_ROLLOUT,
    Algorithm,
    InputError,
    RunContext,
    RunSpec,
    eval_seed,
    input_file,
    save_checkpoint,
)

SEQUENCES = "sequences.json"
DECIDE = ("events", "every")


@dataclass(frozen=True)
class CortexConfig(hogwild.ActorCriticConfig):
    # The actor-critic's settings (algorithms/hogwild.py), per decision; these differ from A3C's defaults.
    lr: float = 5e-4
    gamma: float = 0.95
    n_steps: int = 10  # decisions per update (one whole episode in either mode: 3 events, or 10 at decide_every=5)
    behaviours: str = input_file()  # a bc-separate-freeze checkpoint.pt or run folder; empty: the run needs one (`needs`)
    behaviour_hidden: int = 128  # the behaviours' feature width (checked against the checkpoint)
    decide: str = "events"  # "events": at the scripted phase exits, the author's rewards; "every": every decide_every steps, env reward
    decide_every: int = 5  # env steps per decision in "every" mode (it must divide the 50-step episode)
    lstm: int = 32  # the author's sequencer: LSTMCell(128, 32)
    # With `behaviours` empty, the run needs a bc-separate-freeze run at these budgets (`needs`).
    bc_approach_episodes: int = 400
    bc_manipulate_episodes: int = 200
    bc_retract_episodes: int = 600
    bc_eval_every: int = 50
    bc_eval_episodes: int = 20


def decisions_per_episode(config: CortexConfig) -> int:
    """Constant in both modes, so the shared counter (decisions) measures episodes too."""
    return len(CHOICES) if config.decide == "events" else fetch.EPISODE_STEPS // config.decide_every


def env_steps(decisions: int, config: CortexConfig) -> int:
    """Env steps behind a count of decisions (every episode runs its 50 steps in either mode)."""
    return decisions * fetch.EPISODE_STEPS // decisions_per_episode(config)


# ---------------------------------------------------------------- the sequencer network


class Sequencer(hogwild.RecurrentActorCritic):
    """Frozen features (+ previous choice) -> LSTMCell -> logits over the behaviours and a value: the
    Hogwild actor-critic with no encoder of its own (the behaviours' frozen features are its input)."""

    def __init__(self, inputs: int, hidden: int = 32) -> None:
        super().__init__(nn.Identity(), inputs, len(CHOICES), hidden)


@dataclass
class CortexProblem(hogwild.Problem[CortexConfig]):
    """The Hogwild problem on Fetch: the sequencer's env, its network, episode figures and budget in decisions."""

    behaviours: str = ""  # the checkpoint file (resolved): every worker loads its own frozen copy
    seed: int = 0

    def make_env(self) -> SequencerEnv:
        net = load_behaviours(Path(self.behaviours), self.config.behaviour_hidden)
        return SequencerEnv(self.reward, net, self.config.decide_every, self.seed, self.config.workers, self.config.decide)

    def make_model(self) -> Sequencer:
        return Sequencer(self.config.behaviour_hidden + len(CHOICES), self.config.lstm)

    def inputs(self, obs: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(obs).unsqueeze(0).to(self.device)

    def finished(self, info: dict[str, Any], steps: int, ret: float) -> dict[str, Any]:
        return {"success": float(info.get("is_success", 0.0)), "ret": ret}

    def train_figures(self, episodes: list[dict[str, Any]]) -> dict[str, float]:
        if not episodes:
            return {}
        return {
            "train_success": float(np.mean([e["success"] for e in episodes])),
            "train_return": float(np.mean([e["ret"] for e in episodes])),
        }

    def schedule(self, spec: Any) -> tuple[int, int]:
        per = decisions_per_episode(self.config)
        return spec.episodes * per, (spec.eval_every or spec.episodes) * per


# ---------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class Evaluation:
    success_rate: float
    return_mean: float
    phase_agreement: float
    trace: list[int]  # the first episode's behaviour per env step
    phases: list[int]  # the scripted detector's phase at those steps


def evaluate(
    problem: CortexProblem, env: SequencerEnv, weights: dict[str, Any], run_seed: int, episodes: int, record: Recorder | None = None
) -> Evaluation:
    """Greedy choices (argmax) on the run's evaluation seeds, the same episodes at every point.

    `record(j)` gives the recorder for evaluation episode j (ctx.rollout): it draws the chosen
    behaviour at every env step beside the scripted phase detector's, and changes nothing."""
    model = problem.make_model().to(problem.device)
    model.load_state_dict(weights["model"])
    wins, returns, agree, first = 0, [], [], None
    with torch.inference_mode():
        for j in range(episodes):
            with record(j) if record is not None else NULL_ROLLOUT as rec:
                obs, _ = env.begin(eval_seed(run_seed, j), rec)
                state, done = model.initial_state(), False
                info: dict[str, Any] = {}
                while not done:
                    logits, _, state = model(problem.inputs(obs), state)
                    obs, _, terminated, truncated, info = env.step(int(logits.argmax(-1).item()))
                    done = terminated or truncated
                rec.outcome(success=float(bool(info.get("is_success", 0.0))), **{"return": env.ret})
            wins += bool(info.get("is_success", 0.0))
            returns.append(env.ret)
            agree.append(agreement(env.trace, env.phases))
            if first is None:
                first = (list(env.trace), list(env.phases))
    assert first is not None
    return Evaluation(wins / episodes, float(np.mean(returns)), float(np.mean(agree)), *first)


# ---------------------------------------------------------------- behaviours trained in the run


def bc_config(config: CortexConfig) -> reactive_bc.ReactiveConfig:
    return reactive_bc.ReactiveConfig(
        hidden=config.behaviour_hidden,
        approach_episodes=config.bc_approach_episodes,
        manipulate_episodes=config.bc_manipulate_episodes,
        retract_episodes=config.bc_retract_episodes,
    )


def needs(spec: RunSpec, config: CortexConfig) -> dict[str, RunSpec]:
    """With `behaviours` empty, the run needs a finished bc-separate-freeze run of its seed at the
    bc_* budgets (under `sparse`: BC ignores the reward). The runner runs it first, into the same
    store, once for every cortex run that needs it: the fig12 thesis runs are the quick profile's."""
    if config.behaviours:
        return {}
    bc = bc_config(config)
    total = bc.approach_episodes + bc.manipulate_episodes + bc.retract_episodes
    return {
        "behaviours": RunSpec(
            SOURCE, fetch.FAMILY, "sparse", spec.seed, total, None, config.bc_eval_every, config.bc_eval_episodes, dataclasses.asdict(bc)
        )
    }


# ---------------------------------------------------------------- the run


def validate(config: CortexConfig) -> None:
    """One sentence for a config that cannot run: bad numbers, or behaviours that are not a finished
    bc-separate-freeze model of the expected shape."""
    hogwild.check_actor_critic(config, "temporal-cortex")
    for key in ("decide_every", "lstm", "behaviour_hidden", "bc_eval_every", "bc_eval_episodes"):
        if getattr(config, key) < 1:
            raise InputError(f"{key} of temporal-cortex must be at least 1, not {getattr(config, key)}")
    if config.decide not in DECIDE:
        raise InputError(f"decide of temporal-cortex must be one of {', '.join(DECIDE)}, not {config.decide!r}")
    if fetch.EPISODE_STEPS % config.decide_every:
        raise InputError(f"decide_every must divide the {fetch.EPISODE_STEPS}-step episode, not {config.decide_every}")
    if config.behaviours:
        path = checkpoint_path(config.behaviours)
        if not path.is_file():
            raise InputError(f"behaviour checkpoint {path} does not exist (give a {SOURCE} run's checkpoint.pt or run folder)")
        load_behaviours(path, config.behaviour_hidden)
    else:
        for stage in CHOICES:
            if getattr(config, f"bc_{stage}_episodes") < 1:
                raise InputError(f"bc_{stage}_episodes of temporal-cortex must be at least 1")


def train(ctx: RunContext) -> dict[str, Any]:
    spec, config = ctx.spec, ctx.config
    if config.behaviours:
        path, source = checkpoint_path(config.behaviours).resolve(), str(checkpoint_path(config.behaviours))
        trained: dict[str, Any] = {}
    else:
        dep = ctx.needs["behaviours"]
        path, source = dep.checkpoint, f"run {dep.run_id}"
        trained = {"behaviour_episodes": dep.summary["episodes"], "behaviour_env_steps": dep.summary["env_steps"]}
    problem = CortexProblem(spec.reward, config, device=ctx.device, behaviours=str(path), seed=spec.seed)
    env = problem.make_env()
    # The same behaviours under the hand-coded switching, on the same evaluation episodes: the yardstick.
    scripted = bc_policy.evaluate(env.env, env.net, CHOICES, spec.seed, ctx.eval_episodes)
    per = decisions_per_episode(config)
    sequences: list[dict[str, Any]] = []
    result: Evaluation | None = None
    steps = episodes = 0
    for steps, episodes, weights, figures in hogwild.hogwild(ctx, problem):

        def record(j: int, episodes: int = episodes, steps: int = steps) -> Any:
            note = f"the sequencer's greedy choices (rollouts/r{j}/behaviour) beside the scripted switching (scripted_phase)"
            return ctx.rollout(j, episode=episodes, env_step=env_steps(steps, config), note=note + f", eval seed {eval_seed(spec.seed, j)}")

        result = evaluate(problem, env, weights, spec.seed, ctx.eval_episodes, record)
        sequence = run_length(result.trace)
        ctx.log(
            episode=episodes,
            env_step=env_steps(steps, config),
            success_rate=result.success_rate,
            return_mean=result.return_mean,
            phase_agreement=result.phase_agreement,
            sequence=sequence,
            **figures,
        )
        chosen, scripted_phase = [NAMES[c] for c in result.trace], [Phase(p).name.lower() for p in result.phases]
        point = {"episode": episodes, "eval_seed": eval_seed(spec.seed, 0), "sequence": sequence}
        sequences.append({**point, "chosen": chosen, "scripted_phase": scripted_phase})
        ctx.write_text(SEQUENCES, json.dumps(sequences, indent=1))
    env.close()
    assert result is not None
    save_checkpoint(ctx.run_dir / CHECKPOINT, {"algorithm": "temporal-cortex", "config": dataclasses.asdict(config), **weights})
    return {
        "episodes": episodes,
        "env_steps": env_steps(steps, config),
        "decide": config.decide,
        "decisions": steps,
        "decisions_per_episode": per,
        "success_rate": result.success_rate,
        "phase_agreement": result.phase_agreement,
        "sequence": run_length(result.trace),
        "behaviours": source,
        "behaviours_sha256": weights_sha256(path),
        "behaviours_scripted_success": scripted,
        **trained,
    }


TEMPORAL_CORTEX = Algorithm(
    name="temporal-cortex",
    envs=reactive_bc.FETCH,
    config=CortexConfig,
    train=train,
    budget_units=("episodes",),
    default_budget=9000,  # the author's Figure 4 runs about 9000 episodes
    default_eval_every=500,
    default_eval_episodes=50,
    description="learned LSTM sequencer (A3C) over frozen bc-separate-freeze behaviours",
    validate=validate,
    rollout_states=("behaviour", "scripted_phase"),
    needs=needs,
    resources=hogwild.resources,
)
