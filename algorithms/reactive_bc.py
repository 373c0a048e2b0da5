"""Behaviour cloning of reactive behaviours (thesis 3.3): one trainer, five schedules as data.

Online imitation, as in the thesis author's code: in the phase being learned the learner's action is
executed and the expert's action for the state it reached is the label (MSE, Adam, one update per
step). Phase switching and the gripper stay scripted for the reactive schedules; `bc-e2e` is one
network with four outputs that acts, and is labelled, over the whole episode.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from algorithms import bc_update, e2e_parts
from algorithms.bc_policy import E2E, LearnedController, ReactiveNet, evaluate, head_width, label, learns, to_action
from harness.envs import fetch
from harness.envs.fetch import Phase
from harness.plugin import (
    Algorithm,
    InputError,
    RunContext,
    added_field,
    eval_seed,
    input_file,
    load_checkpoint,
    one_process,
    save_checkpoint,
    train_seed,
)

FETCH = {fetch.FAMILY: ("sparse", "dense")}


# ---------------------------------------------------------------- schedules


@dataclass(frozen=True)
class Schedule:
    """How an algorithm learns: its stages in order, who acts in phases already learned, when to freeze.

    `earlier_learned_act`: in a later stage, the behaviours learned before act in their phases
    (sequential) or the scripted expert does (separate). `freeze_after`: the stage after which the
    feature extractor stops learning.
    """

    stages: tuple[str, ...]
    earlier_learned_act: bool
    freeze_after: str | None

    def acting(self, stage_index: int) -> tuple[str, ...]:
        """The learned heads that act while stage `stage_index` trains (and is evaluated)."""
        if self.stages == (E2E,):
            return (E2E,)
        return self.stages[: stage_index + 1] if self.earlier_learned_act else (self.stages[stage_index],)


REACTIVE = ("approach", "manipulate", "retract")
SCHEDULES = {
    "bc-e2e": Schedule((E2E,), False, None),
    "bc-sequential": Schedule(REACTIVE, True, None),
    "bc-sequential-freeze": Schedule(REACTIVE, True, "approach"),
    "bc-separate": Schedule(REACTIVE, False, None),
    "bc-separate-freeze": Schedule(REACTIVE, False, "approach"),
}


@dataclass(frozen=True)
class BCConfig:
    lr: float = 1e-4
    hidden: int = 128
    init_from: str = input_file()  # a checkpoint (.pt) of this algorithm: continue after its last finished stage
    eval_only: bool = False  # evaluate the init_from model with every behaviour learned; no training


@dataclass(frozen=True)
class E2EConfig(BCConfig):
    # The ablation's factors (docs/e2e-ablation.md), each at the baseline as the thesis describes it by
    # default; a field at its default stays out of the run id, so runs stored before it existed keep theirs.
    gripper: str = added_field("learned")  # learned: 4 outputs, gripper by MSE; scripted: x, y, z out, gripper from the tracker's phase
    data: str = added_field(
        "learner"
    )  # who acts in training: learner, expert (its states labelled), dagger (expert w.p. 1 - episode/budget)
    replay: bool = added_field(False)  # keep every labelled pair; each env step one minibatch update from all of them
    batch: int = added_field(64)  # minibatch size with replay
    phase_input: bool = added_field(False)  # the tracker's phase, one-hot, appended to the 28 inputs
    normalise: bool = added_field(False)  # inputs standardised by their running mean and std over training
    action_noise: float = added_field(0.0)  # Gaussian sigma on the learner's executed action in training (0: none)


GRIPPERS, DATA = ("learned", "scripted"), ("learner", "expert", "dagger")


@dataclass(frozen=True)
class ReactiveConfig(BCConfig):
    # Stage budgets in training episodes (the author's README); a stage also ends at 100% success.
    approach_episodes: int = 2500
    manipulate_episodes: int = 2000
    retract_episodes: int = 3000
    stop_after: str = ""  # train the schedule up to and including this stage only


_DEFAULTS = ReactiveConfig()
REACTIVE_BUDGET = _DEFAULTS.approach_episodes + _DEFAULTS.manipulate_episodes + _DEFAULTS.retract_episodes  # total cap


# ---------------------------------------------------------------- the network's shape


def head_sizes(schedule: Schedule, config: BCConfig | None = None) -> dict[str, int]:
    if schedule.stages == (E2E,):
        return {E2E: 3 if getattr(config, "gripper", "learned") == "scripted" else fetch.ACTION_DIM}
    return {s: 3 for s in schedule.stages}


def make_net(schedule: Schedule, config: BCConfig) -> ReactiveNet:
    """The network a config asks for (bc-e2e's factors change its outputs and inputs)."""
    phase_input, normalise = getattr(config, "phase_input", False), getattr(config, "normalise", False)
    return ReactiveNet(head_sizes(schedule, config), config.hidden, phase_input, normalise)


# ---------------------------------------------------------------- training


def trainable(net: ReactiveNet, stage: str, frozen: bool) -> list[nn.Parameter]:
    params = list(net.heads[stage].parameters())
    return params if frozen else list(net.features.parameters()) + params


def train_episode(
    env: Any, net: ReactiveNet, opt: torch.optim.Optimizer, stage: str, acting: tuple[str, ...], seed: int
) -> tuple[int, int, float]:
    """One online-imitation episode; returns (env steps, learned steps, summed MSE over the learned steps)."""
    obs, _ = env.reset(seed=seed)
    helper = LearnedController(net, tuple(h for h in acting if h != stage))  # acts outside the learned phase
    tracker = fetch.PhaseTracker()
    steps, learned, loss_sum, done = 0, 0, 0.0, False
    while not done:
        phase = tracker.update(obs)
        if learns(stage, phase):
            out, loss = bc_update.update(
                net, stage, torch.from_numpy(fetch.policy_input(obs)), torch.from_numpy(label(stage, phase, obs)), opt
            )
            loss_sum += loss
            learned += 1
            action = to_action(phase, out.numpy(), stage == E2E)
        else:
            action = helper.action(phase, obs)
        obs, _, terminated, truncated, _ = env.step(action)
        steps += 1
        done = terminated or truncated
    return steps, learned, loss_sum


def train_e2e_episode(
    env: Any, net: ReactiveNet, opt: torch.optim.Optimizer, config: E2EConfig, seed: int, beta: float, stats: Any, replay: Any
) -> tuple[int, int, float]:
    """One training episode of bc-e2e over the whole task: every step labelled by the expert and one
    Adam update, on that state alone (online, the default) or on a minibatch from `replay`. Who acts
    follows `config.data` (the learner; the expert; the expert with probability `beta`), the learner's
    action with `config.action_noise`. `stats` (PhaseStats) counts phases and gripper agreement.
    Returns (env steps, learned steps, summed loss); with every factor at its default it is exactly
    train_episode's e2e stage."""
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)  # drawn from only by dagger, noise and replay
    tracker = fetch.PhaseTracker()
    scripted = config.gripper == "scripted"
    steps, loss_sum, done = 0, 0.0, False
    while not done:
        phase = tracker.update(obs)
        raw = net.raw_input(obs, phase)
        target = label(E2E, phase, obs)[:3] if scripted else label(E2E, phase, obs)
        if net.norm is not None:
            net.norm.observe(raw)
        x = net.standardise(torch.from_numpy(raw))
        if replay is None:
            out, loss = bc_update.update(net, E2E, x, torch.from_numpy(target), opt)
            mine = out.numpy()
        else:
            with torch.no_grad():
                mine = net(x, E2E).numpy()
            replay.add(raw, target)
            xb, yb = replay.sample(rng, config.batch)
            _, loss = bc_update.update(net, E2E, net.standardise(xb), yb, opt)
        loss_sum += loss
        stats.add(phase, mine, target)
        if config.data == "expert" or (config.data == "dagger" and rng.random() < beta):
            action = to_action(phase, fetch.scripted_motion(phase, obs), e2e=False)
        else:
            if config.action_noise > 0:
                mine = mine + rng.normal(0.0, config.action_noise, size=mine.shape).astype(np.float32)
            action = to_action(phase, mine, not scripted)
        obs, _, terminated, truncated, _ = env.step(action)
        steps += 1
        done = terminated or truncated
    return steps, steps, loss_sum


def stage_budgets(config: BCConfig, schedule: Schedule, total: int) -> dict[str, int]:
    if schedule.stages == (E2E,):
        return {E2E: total}
    return {s: getattr(config, f"{s}_episodes") for s in schedule.stages}


STAGE_KEYS = {"algorithm", "hidden", "stages_done", "frozen", "episodes", "env_steps", "model"}


def load_stage_checkpoint(path: str) -> dict[str, Any]:
    """A checkpoint to start from (`init_from`): a stage-<name>.pt or checkpoint.pt of a BC run."""
    ckpt = load_checkpoint(path)
    if not STAGE_KEYS <= set(ckpt):
        raise InputError(f"checkpoint {path} was not written by a behaviour-cloning run")
    return ckpt


def check_checkpoint(name: str, config: BCConfig, ckpt: dict[str, Any], path: str) -> None:
    """A checkpoint fits this run only if it is this algorithm's, with this network's shapes."""
    if ckpt["algorithm"] != name:
        raise InputError(f"checkpoint {path} is from {ckpt['algorithm']}, not {name}")
    expected = make_net(SCHEDULES[name], config).state_dict()
    got = ckpt["model"]
    if set(got) != set(expected) or any(tuple(got[k].shape) != tuple(v.shape) for k, v in expected.items()):
        raise InputError(f"checkpoint {path} has another network shape than {name} with hidden={config.hidden}")


def make_validate(name: str):
    schedule = SCHEDULES[name]

    def validate(config: BCConfig) -> None:
        stop = getattr(config, "stop_after", "")
        if stop and stop not in schedule.stages:
            raise InputError(f"unknown stage {stop!r} for {name}; its stages: {', '.join(schedule.stages)}")
        if config.eval_only and not config.init_from:
            raise InputError(f"eval_only needs init_from=PATH, the checkpoint of a finished {name} run")
        if config.hidden <= 0 or config.lr <= 0:
            raise InputError(f"lr and hidden of {name} must be positive")
        for s in schedule.stages:
            if s != E2E and getattr(config, f"{s}_episodes") <= 0:
                raise InputError(f"{s}_episodes of {name} must be positive")
        if isinstance(config, E2EConfig):
            if config.gripper not in GRIPPERS or config.data not in DATA:
                raise InputError(f"{name}: gripper is one of {', '.join(GRIPPERS)} and data one of {', '.join(DATA)}")
            if config.batch <= 0 or config.action_noise < 0:
                raise InputError(f"{name}: batch must be positive and action_noise at least 0")
        if config.init_from:
            check_checkpoint(name, config, load_stage_checkpoint(config.init_from), config.init_from)

    return validate


@dataclass
class Progress:
    """Everything a run has counted: saved in every checkpoint, so a resumed run goes on exactly."""

    todo: list[str]  # the stages this run trains, in order
    k: int = 0  # index into todo of the stage in progress
    used: int = 0  # training episodes of the stage in progress
    episodes: int = 0  # training episodes in all
    env_steps: int = 0
    losses: float = 0.0  # summed MSE since the last evaluation point
    labelled: int = 0  # learned steps since the last evaluation point
    success: float | None = None  # the stage's last evaluation
    stages_done: list[str] = dataclasses.field(default_factory=list)
    frozen: bool = False
    figures: dict[str, Any] = dataclasses.field(default_factory=dict)
    first_full: int | None = None  # training episodes when the last stage first reached 100%


def start(ctx: RunContext, name: str, net: ReactiveNet) -> tuple[Progress, dict[str, Any] | None]:
    """The run's progress: continued from its own checkpoint, from `init_from`, or new."""
    schedule, config = SCHEDULES[name], ctx.config
    if ctx.resume is not None:
        net.load_state_dict(ctx.resume["model"])
        torch.set_rng_state(ctx.resume["torch_rng"])
        return Progress(**ctx.resume["progress"]), ctx.resume.get("optimizer")
    done, frozen, episodes, env_steps = [], False, 0, 0
    if config.init_from:
        ckpt = load_stage_checkpoint(config.init_from)
        net.load_state_dict(ckpt["model"])
        done, frozen = list(ckpt["stages_done"]), bool(ckpt["frozen"])
        episodes, env_steps = int(ckpt["episodes"]), int(ckpt["env_steps"])
    stop = getattr(config, "stop_after", "") or schedule.stages[-1]
    todo = [] if config.eval_only else [s for s in schedule.stages[: schedule.stages.index(stop) + 1] if s not in done]
    return Progress(todo, episodes=episodes, env_steps=env_steps, stages_done=done, frozen=frozen), None


def make_train(name: str):
    schedule = SCHEDULES[name]

    def train(ctx: RunContext) -> dict[str, Any]:
        spec, config = ctx.spec, ctx.config
        torch.manual_seed(spec.seed)
        net = make_net(schedule, config)
        p, optimizer_state = start(ctx, name, net)
        env = fetch.make_env(spec.reward)
        budgets = stage_budgets(config, schedule, ctx.budget)
        e2e = isinstance(config, E2EConfig)
        stats = e2e_parts.PhaseStats()  # bc-e2e's training diagnostics since the last evaluation point
        replay = None
        if e2e and config.replay:
            saved = ctx.resume.get("replay") if ctx.resume is not None else None
            replay = e2e_parts.Replay.from_state(saved) if saved else e2e_parts.Replay(net.in_dim, head_width(net))

        def point(stage: str, heads: tuple[str, ...], loss: float | None) -> float:
            nonlocal stats

            def record(j: int) -> Any:
                note = f"stage {stage}, learned heads acting: {', '.join(heads)}, eval seed {eval_seed(spec.seed, j)}"
                return ctx.rollout(j, episode=p.episodes, env_step=p.env_steps, note=note)

            ended: list[tuple[bool, Phase]] = []
            success = evaluate(env, net, heads, spec.seed, ctx.eval_episodes, record, ended)
            diagnostics = {**e2e_parts.failed_phases(ended), **stats.figures(config.gripper == "learned")} if e2e else {}
            stats = e2e_parts.PhaseStats()
            ctx.log(episode=p.episodes, env_step=p.env_steps, stage=stage, success_rate=success, train_mse=loss, **diagnostics)
            return success

        def save(opt: torch.optim.Optimizer | None, files: tuple[str, ...] = ()) -> None:
            state = {"algorithm": name, "hidden": config.hidden, "stages_done": p.stages_done, "frozen": p.frozen}
            state |= {"episodes": p.episodes, "env_steps": p.env_steps, "model": net.state_dict()}
            for file in files:  # stage checkpoints: what init_from starts from
                save_checkpoint(ctx.run_dir / file, state)
            ctx.checkpoint(
                state
                | {"progress": dataclasses.asdict(p), "torch_rng": torch.get_rng_state()}
                | ({"optimizer": opt.state_dict()} if opt else {})
                | ({"replay": replay.state()} if replay is not None else {})
            )

        if ctx.resume is None and p.todo and not p.stages_done:
            # Episode 0: the untrained controller, the baseline every learning curve starts from.
            p.success = point(p.todo[0], schedule.acting(schedule.stages.index(p.todo[0])), None)
        while p.k < len(p.todo) and p.episodes < ctx.budget:
            stage = p.todo[p.k]
            acting = schedule.acting(schedule.stages.index(stage))
            net.features.requires_grad_(not p.frozen)
            # A fresh Adam per stage, as each of the author's stage scripts had (fused: same maths, 1.5x faster).
            opt = torch.optim.Adam(trainable(net, stage, p.frozen), lr=config.lr, fused=True)
            if optimizer_state is not None:  # resuming mid-stage
                opt.load_state_dict(optimizer_state)
                optimizer_state = None
            while p.used < budgets[stage] and p.episodes < ctx.budget and p.success != 1.0:
                seed = train_seed(spec.seed, p.episodes)
                if e2e:
                    beta = 1.0 - p.episodes / ctx.budget  # dagger: the expert's share of the actions, 1 -> 0
                    steps, learned, loss_sum = train_e2e_episode(env, net, opt, config, seed, beta, stats, replay)
                else:
                    steps, learned, loss_sum = train_episode(env, net, opt, stage, acting, seed)
                p.used, p.episodes, p.env_steps = p.used + 1, p.episodes + 1, p.env_steps + steps
                p.losses, p.labelled = p.losses + loss_sum, p.labelled + learned
                ctx.tick(p.episodes)
                if p.used % ctx.eval_every == 0 or p.used == budgets[stage] or p.episodes == ctx.budget:
                    p.success = point(stage, acting, p.losses / p.labelled if p.labelled else None)
                    p.losses, p.labelled = 0.0, 0
                    save(opt)
            p.figures[f"{stage}_episodes"], p.figures[f"{stage}_success"] = p.used, p.success
            if p.success == 1.0 and stage == schedule.stages[-1] and p.first_full is None:
                p.first_full = p.episodes
            p.stages_done.append(stage)
            p.frozen = p.frozen or schedule.freeze_after == stage
            p.k, p.used, p.success = p.k + 1, 0, None
            save(None, (f"stage-{stage}.pt",))
        final = point("final", schedule.stages, None)
        env.close()
        return {
            "episodes": p.episodes,
            "env_steps": p.env_steps,
            "success_rate": final,
            "episodes_to_100": p.first_full,
            "stages_done": ",".join(p.stages_done),
            **p.figures,
        }

    return train


def _algorithm(name: str, description: str) -> Algorithm:
    reactive = SCHEDULES[name].stages != (E2E,)
    return Algorithm(
        name=name,
        envs=FETCH,
        config=ReactiveConfig if reactive else E2EConfig,
        train=make_train(name),
        budget_units=("episodes",),
        default_budget=REACTIVE_BUDGET if reactive else 20000,  # e2e: the thesis's 20000 episodes
        default_eval_every=100,
        default_eval_episodes=100,
        description=description,
        validate=make_validate(name),
        resumable=True,
        resources=one_process,
    )


BC_E2E = _algorithm("bc-e2e", "end-to-end behaviour cloning: one 4-output network over the whole episode")
BC_SEQUENTIAL = _algorithm("bc-sequential", "approach, manipulate, retract learned in turn; learned ones act later")
BC_SEQUENTIAL_FREEZE = _algorithm("bc-sequential-freeze", "sequential, feature extractor frozen after approach")
BC_SEPARATE = _algorithm("bc-separate", "each behaviour learned with the others scripted")
BC_SEPARATE_FREEZE = _algorithm("bc-separate-freeze", "separate, feature extractor frozen after approach")
