"""The temporal cortex (beyond the thesis, its ch. 5 and its author's `LSTM/` code); plugin `temporal-cortex`.

Instead of the hand-coded phase switching of the reactive schedules, a recurrent actor-critic learns
which frozen behaviour to fire, by reinforcement learning:

- behaviours: the approach / manipulate / retract heads and feature extractor of a finished
  `bc-separate-freeze` run, loaded frozen (never in an optimiser); `behaviours=PATH` names its
  checkpoint.pt or run folder, or, left empty, the run trains them first into `RUN/behaviours/`
  (a bc-separate-freeze run at the `bc_*` budgets, deterministic from the seed; a sibling run of the
  same store with the same seed and budgets lends its copy instead of training them again);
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
- training: the Hogwild advantage actor-critic of algorithms/a3c.py (shared Adam, GAE, entropy bonus,
  the same workers, counter, snapshots and failure handling), through an `a3c.Problem` whose env is
  the sequencer's view of Fetch; nothing of the loop is copied here.

Evaluation: greedy choices on the run's evaluation seeds; every evaluation point also records the
behaviour chosen at every step of its first episode (`sequences.json`, and `sequence` in metrics.csv).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from algorithms import a3c, reactive_bc
from algorithms.reactive_bc import Recorder
from harness import checkpoint
from harness.envs import fetch
from harness.envs.fetch import Phase
from harness.errors import InputError
from harness.plugin import Algorithm, RunContext, eval_seed, train_seed
from harness.store import atomic_write_text
from harness.telemetry import NULL_ROLLOUT

SOURCE = "bc-separate-freeze"  # the algorithm whose learned, frozen behaviours the cortex sequences
CHOICES = ("approach", "manipulate", "retract")  # action index -> behaviour
PHASES = tuple(reactive_bc.BEHAVIOURS[c] for c in CHOICES)
SEQUENCES = "sequences.json"
BEHAVIOURS_KEY = "key.txt"  # in RUN/behaviours/, written last: what they were trained from
BEHAVIOURS_FIGURES = "figures.json"
HOLD = len(CHOICES)  # trace code of the scripted hold after the retract-exit event (events mode)
NAMES = (*CHOICES, "hold")
LETTERS = "AMRH"
DECIDE = ("events", "every")
EVENT_REWARDS = {  # events mode, per decision: (phase exit reached, not reached) for the first two, (success, failure) for the third
    "dense": ((1.0, -1.0), (1.0, -1.0), (1.0, -1.0)),
    "sparse": ((-1.0, -1.0), (-1.0, -1.0), (10.0, -1.0)),
}


@dataclass(frozen=True)
class CortexConfig:
    behaviours: str = ""  # a bc-separate-freeze checkpoint.pt or run folder; empty: train them first in this run
    behaviour_hidden: int = 128  # the behaviours' feature width (checked against the checkpoint)
    decide: str = "events"  # "events": at the scripted phase exits, the author's rewards; "every": every decide_every steps, env reward
    decide_every: int = 5  # env steps per decision in "every" mode (it must divide the 50-step episode)
    lstm: int = 32  # the author's sequencer: LSTMCell(128, 32)
    # The A3C machinery's settings (algorithms/a3c.py), per decision.
    workers: int = 2
    lr: float = 5e-4
    gamma: float = 0.95
    gae_lambda: float = 1.0
    entropy_coef: float = 0.01
    value_coef: float = 0.5
    n_steps: int = 10  # decisions per update (one whole episode in either mode: 3 events, or 10 at decide_every=5)
    max_grad_norm: float = 40.0
    # Behaviours trained in this run when `behaviours` is empty: bc-separate-freeze at these budgets.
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


# ---------------------------------------------------------------- frozen behaviours


def checkpoint_path(behaviours: str) -> Path:
    """A run folder names its checkpoint.pt."""
    path = Path(behaviours)
    return path / checkpoint.CHECKPOINT if path.is_dir() else path


def load_behaviours(path: Path, hidden: int) -> reactive_bc.ReactiveNet:
    """The finished bc-separate-freeze network, checked, frozen and in eval mode."""
    ckpt = reactive_bc.load_stage_checkpoint(str(path))
    reactive_bc.check_checkpoint(SOURCE, reactive_bc.ReactiveConfig(hidden=hidden), ckpt, str(path))
    missing = [s for s in CHOICES if s not in ckpt["stages_done"]]
    if missing:
        raise InputError(f"checkpoint {path} of {SOURCE} has not learned {', '.join(missing)} yet")
    net = reactive_bc.ReactiveNet(reactive_bc.head_sizes(reactive_bc.SCHEDULES[SOURCE]), hidden)
    net.load_state_dict(ckpt["model"])
    return net.requires_grad_(False).eval()


def weights_sha256(path: Path) -> str:
    """The behaviours' weights, hashed by name and value: the same for the same weights, whatever
    file they were saved to (torch.save's bytes carry the file's name)."""
    digest = hashlib.sha256()
    for name, tensor in sorted(checkpoint.load(path)["model"].items()):
        digest.update(name.encode())
        digest.update(tensor.contiguous().numpy().tobytes())
    return digest.hexdigest()


# ---------------------------------------------------------------- the sequencer's env


class SequencerEnv:
    """FetchPickAndPlace as the sequencer sees it: action i fires behaviour CHOICES[i] until the next
    decision (`decide`: the next scripted phase-exit event, or `decide_every` env steps); the
    observation is the behaviours' frozen features of the policy input and the previous choice (one-hot).

    Training resets follow the A3C worker: its first `reset(seed=rank)` starts that worker's stream of
    training episodes, train_seed(run seed, rank + workers * k), disjoint from the evaluation seeds.
    `trace` is the behaviour run at every env step of the current episode (HOLD for the scripted
    hold), `phases` what the scripted phase detector says at those steps.
    """

    def __init__(
        self, reward: str, net: reactive_bc.ReactiveNet, decide_every: int, run_seed: int, workers: int, decide: str = "events"
    ) -> None:
        self.env = fetch.make_env(reward)
        self.reward = reward
        self.net, self.decide_every, self.decide = net, decide_every, decide
        self.run_seed, self.workers = run_seed, workers
        self.stream, self.k = 0, 0
        self.tracker = fetch.PhaseTracker()
        self.trace: list[int] = []
        self.phases: list[int] = []
        self.obs: dict = {}
        self.info: dict = {}
        self.prev = -1
        self.decision = 0  # decisions made in this episode
        self.over = False  # the env's episode has ended (events mode may still owe decisions)
        self.ret = 0.0  # the env's reward summed over the current episode
        self.record: Any = NULL_ROLLOUT  # the recorder of the episode in progress (evaluation only)

    @property
    def obs_dim(self) -> int:
        return self.net.features[-2].out_features + len(CHOICES)

    def _view(self) -> np.ndarray:
        with torch.inference_mode():
            features = self.net.features(torch.from_numpy(fetch.policy_input(self.obs))).numpy()
        onehot = np.zeros(len(CHOICES), dtype=np.float32)
        if self.prev >= 0:
            onehot[self.prev] = 1.0
        return np.concatenate([features, onehot]).astype(np.float32)

    def begin(self, seed: int, record: Any = NULL_ROLLOUT) -> tuple[np.ndarray, dict]:
        """Start an episode from `env.reset(seed=seed)`; `record` (a ctx.rollout recorder) gets its steps."""
        self.obs, info = self.env.reset(seed=seed)
        self.record = record
        if record.active:
            fetch.record_scene(self.env, record)
        self.tracker.reset()
        self.trace, self.phases, self.prev, self.ret = [], [], -1, 0.0
        self.decision, self.over, self.info = 0, False, {}
        return self._view(), info

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        if seed is not None:  # the worker's rank
            self.stream, self.k = seed, 0
        episode = self.stream + self.workers * self.k
        self.k += 1
        return self.begin(train_seed(self.run_seed, episode))

    def motion(self, choice: int, obs: dict) -> np.ndarray:
        """The env action of behaviour `choice` in this state: its frozen head's (x, y, z) and its gripper
        command; HOLD: no motion, gripper closed (the author's scripted hold)."""
        if choice == HOLD:
            return reactive_bc.to_action(Phase.HOLD, np.zeros(3, dtype=np.float32), e2e=False)
        with torch.inference_mode():
            xyz = self.net(torch.from_numpy(fetch.policy_input(obs)), CHOICES[choice]).numpy()
        return reactive_bc.to_action(PHASES[choice], xyz, e2e=False)

    def _env_step(self, choice: int) -> float:
        """One env step with behaviour `choice`; the env's reward."""
        self.trace.append(choice)
        self.phases.append(int(self.tracker.update(self.obs)))
        action = self.motion(choice, self.obs)
        if self.record.active:  # the chosen behaviour is the active one; the scripted switching's beside it
            fetch.record_state(self.record, PHASES[choice] if choice < HOLD else Phase.HOLD, self.obs, action)
            self.record.state("scripted_phase", Phase(self.phases[-1]).name.lower())
            self.record.scalar("decision", self.decision)
        self.obs, reward, terminated, truncated, self.info = self.env.step(action)
        self.ret += float(reward)
        self.over = bool(terminated or truncated)
        if self.record.active:
            self.record.scalar("reward", float(reward))
            self.record.next()
        return float(reward)

    def step(self, choice: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        reward, done = self._step_events(choice) if self.decide == "events" else self._step_every(choice)
        self.prev = choice
        self.decision += 1
        return self._view(), reward, done, False, self.info

    def _step_every(self, choice: int) -> tuple[float, bool]:
        total, n = 0.0, 0
        while n < self.decide_every and not self.over:
            total, n = total + self._env_step(choice), n + 1
        return total / n, self.over

    def _step_events(self, choice: int) -> tuple[float, bool]:
        """Decision k covers scripted phase k: `choice` runs until that phase's exit condition holds or
        the episode ends; the third also runs the scripted hold to the end. The author's reward."""
        phase = PHASES[self.decision]
        started = not self.over
        while not self.over and not fetch.phase_done(phase, self.obs):
            self._env_step(choice)
        reached = started and fetch.phase_done(phase, self.obs)
        last = self.decision == len(CHOICES) - 1
        if last:
            while not self.over:
                self._env_step(HOLD)
            reached = bool(self.info.get("is_success", 0.0))
        hit, miss = EVENT_REWARDS[self.reward][self.decision]
        return (hit if reached else miss), last

    def close(self) -> None:
        self.env.close()


def agreement(trace: list[int], phases: list[int]) -> float:
    """Share of steps where the behaviour run is the one the hand-coded switching would fire (a
    retract choice in its final hold phase counts as agreeing: the retract head holds the block at the goal)."""
    ran = [PHASES[c] if c < HOLD else Phase.HOLD for c in trace]
    return float(np.mean([r == p or (r == Phase.RETRACT and p == Phase.HOLD) for r, p in zip(ran, phases, strict=True)])) if trace else 0.0


def run_length(trace: list[int]) -> str:
    """A compact sequence: 'A12 M5 R13 H20' (letter of the behaviour or H for the scripted hold, consecutive env steps)."""
    out: list[str] = []
    for choice in trace:
        if out and out[-1][0] == LETTERS[choice]:
            out[-1] = f"{LETTERS[choice]}{int(out[-1][1:]) + 1}"
        else:
            out.append(f"{LETTERS[choice]}1")
    return " ".join(out)


# ---------------------------------------------------------------- the sequencer network


class Sequencer(nn.Module):
    """Frozen features (+ previous choice) -> LSTMCell -> logits over the behaviours and a value,
    the interface algorithms/a3c.py's loop drives (initial_state, forward(x, state))."""

    def __init__(self, inputs: int, hidden: int = 32) -> None:
        super().__init__()
        self.lstm = nn.LSTMCell(inputs, hidden)
        self.policy = nn.Linear(hidden, len(CHOICES))
        self.value = nn.Linear(hidden, 1)
        self.hidden = hidden

    def initial_state(self, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        device = self.value.weight.device
        return torch.zeros(batch, self.hidden, device=device), torch.zeros(batch, self.hidden, device=device)

    def forward(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor]):
        h, c = self.lstm(x, state)
        return self.policy(h), self.value(h).squeeze(-1), (h, c)


@dataclass
class CortexProblem(a3c.Problem):
    """The A3C problem on Fetch: the sequencer's env, its network, episode figures and budget in decisions."""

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
                state, done, info = model.initial_state(), False, {}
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


def behaviours_key(ctx: RunContext) -> str:
    """What the behaviours trained in a run depend on: the seed and the bc_* settings (not the reward)."""
    config = ctx.config
    doc = {"source": SOURCE, "seed": ctx.spec.seed, "bc": dataclasses.asdict(bc_config(config))}
    doc |= {"eval_every": config.bc_eval_every, "eval_episodes": config.bc_eval_episodes, "device": ctx.device}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


@contextlib.contextmanager
def _locked(key: str) -> Iterator[None]:
    """One process at a time trains (or copies) the behaviours of a key, so a sibling waits instead of training them twice."""
    with (Path(tempfile.gettempdir()) / f"rrlbench-behaviours-{key}.lock").open("w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def train_behaviours(ctx: RunContext) -> tuple[Path, dict[str, Any], str]:
    """A bc-separate-freeze run into RUN/behaviours/ (its own metrics.csv, checkpoints), from the
    run's seed; the same seed and bc_* budgets give the same behaviours (bit for bit, on CPU), so
    when a sibling run in the same store already trained them (the other reward of the same seed)
    its behaviours/ folder is copied instead. Returns the checkpoint, the BC figures and where they came from."""
    from harness.spec import RunSpec  # a plain dataclass; the BC trainer reads its budget from it
    from harness.telemetry import MetricsLog

    config = ctx.config
    folder = ctx.run_dir / "behaviours"
    key = behaviours_key(ctx)
    with _locked(key):
        for marker in sorted(ctx.run_dir.parent.glob(f"*/behaviours/{BEHAVIOURS_KEY}")):
            done = marker.parent
            if done != folder and marker.read_text() == key and (done / checkpoint.CHECKPOINT).is_file():
                shutil.copytree(done, folder, dirs_exist_ok=True)
                return folder / checkpoint.CHECKPOINT, json.loads((folder / BEHAVIOURS_FIGURES).read_text()), done.parent.name
        folder.mkdir(exist_ok=True)
        bc = bc_config(config)
        total = bc.approach_episodes + bc.manipulate_episodes + bc.retract_episodes
        spec = RunSpec(SOURCE, fetch.FAMILY, "sparse", ctx.spec.seed, total, None, config.bc_eval_every, config.bc_eval_episodes,
                       dataclasses.asdict(bc))  # fmt: skip
        sub = RunContext(spec=spec, config=bc, run_dir=folder, metrics=MetricsLog(folder / "metrics.csv"), device=ctx.device)
        figures = reactive_bc.make_train(SOURCE)(sub)
        atomic_write_text(folder / BEHAVIOURS_FIGURES, json.dumps({k: figures[k] for k in ("episodes", "env_steps")}))
        atomic_write_text(folder / BEHAVIOURS_KEY, key)  # last: it marks the folder complete for siblings
    return folder / checkpoint.CHECKPOINT, figures, ""


# ---------------------------------------------------------------- the run


def validate(config: CortexConfig) -> None:
    """One sentence for a config that cannot run: bad numbers, or behaviours that are not a finished
    bc-separate-freeze model of the expected shape."""
    for key in ("workers", "n_steps", "decide_every", "lstm", "behaviour_hidden", "bc_eval_every", "bc_eval_episodes"):
        if getattr(config, key) < 1:
            raise InputError(f"{key} of temporal-cortex must be at least 1, not {getattr(config, key)}")
    if config.decide not in DECIDE:
        raise InputError(f"decide of temporal-cortex must be one of {', '.join(DECIDE)}, not {config.decide!r}")
    if fetch.EPISODE_STEPS % config.decide_every:
        raise InputError(f"decide_every must divide the {fetch.EPISODE_STEPS}-step episode, not {config.decide_every}")
    if not 0 < config.gamma <= 1 or not 0 <= config.gae_lambda <= 1 or config.lr <= 0:
        raise InputError("gamma must lie in (0, 1], gae_lambda in [0, 1] and lr above 0")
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
        path, bc, sibling = train_behaviours(ctx)
        source = f"copied from run {sibling} (same seed and bc budgets; behaviours/)" if sibling else "trained in this run (behaviours/)"
        trained = {"behaviour_episodes": bc["episodes"], "behaviour_env_steps": bc["env_steps"]}
    problem = CortexProblem(spec.reward, config, device=ctx.device, behaviours=str(path), seed=spec.seed)
    env = problem.make_env()
    # The same behaviours under the hand-coded switching, on the same evaluation episodes: the yardstick.
    scripted = reactive_bc.evaluate(env.env, env.net, CHOICES, spec.seed, spec.eval_episodes)
    per = decisions_per_episode(config)
    sequences: list[dict[str, Any]] = []
    result: Evaluation | None = None
    steps = episodes = 0
    for steps, episodes, weights, figures in a3c.hogwild(ctx, problem):

        def record(j: int, episodes: int = episodes, steps: int = steps) -> Any:
            note = f"the sequencer's greedy choices (rollouts/r{j}/behaviour) beside the scripted switching (scripted_phase)"
            return ctx.rollout(j, episode=episodes, env_step=env_steps(steps, config), note=note + f", eval seed {eval_seed(spec.seed, j)}")

        result = evaluate(problem, env, weights, spec.seed, spec.eval_episodes, record)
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
        atomic_write_text(ctx.run_dir / SEQUENCES, json.dumps(sequences, indent=1))
    env.close()
    assert result is not None
    checkpoint.save(ctx.run_dir / checkpoint.CHECKPOINT, {"algorithm": "temporal-cortex", "config": dataclasses.asdict(config), **weights})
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
)
