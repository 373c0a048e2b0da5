"""The plugin contract: what an algorithm declares, what it is handed, what it returns.

A plugin module imports, of the harness, only this module and the env adapters (`harness.envs`),
besides other plugin modules (`algorithms.*`, `baselines.*`); everything it needs from the harness
(the spec, errors, checkpoints, recordings, files in its run folder, other runs) comes through here.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.atomic import atomic_write_text
from harness.cputime import CpuClock
from harness.errors import InputError
from harness.lifetime import exit_with_parent
from harness.progress import ProgressFile
from harness.spec import RunSpec
from harness.store import CHECKPOINT
from harness.telemetry import NULL_ROLLOUT, MetricsLog, NullRollout, Recording, Rollout

__all__ = [
    "CHECKPOINT",
    "NULL_ROLLOUT",
    "Algorithm",
    "Dependency",
    "Resources",
    "added_field",
    "InputError",
    "RunContext",
    "RunSpec",
    "eval_seed",
    "exit_with_parent",
    "input_file",
    "load_checkpoint",
    "one_process",
    "save_checkpoint",
    "train_seed",
]


@dataclass(frozen=True)
class Resources:
    """What one run holds while it runs, so that a sweep never puts more processes on a machine than
    it has cores: the local pool packs runs by `cpus`, Ray asks for `cpus` and `gpus` per task."""

    cpus: int  # processes that compute at once: the run's own, plus any it starts (Hogwild workers)
    gpus: float = 0.0  # the share of one GPU it uses under `--device cuda` (0: it ignores the device); none under cpu

    def __post_init__(self) -> None:
        if isinstance(self.cpus, bool) or not isinstance(self.cpus, int) or self.cpus < 1:
            raise ValueError(f"cpus must be a whole number of at least 1, not {self.cpus!r}")
        if not isinstance(self.gpus, (int, float)) or not 0 <= self.gpus or (self.gpus > 1 and self.gpus != int(self.gpus)):
            raise ValueError(f"gpus must be a share of one GPU (0 to 1) or a whole number of them, not {self.gpus!r}")


def one_process(spec: RunSpec, config: Any) -> Resources:
    """`Algorithm.resources` of a run that computes in its own process only and ignores `--device`."""
    return Resources(cpus=1)


@dataclass(frozen=True)
class Algorithm:
    """A registered algorithm (or reference policy).

    `train(ctx)` runs the whole budget, logs evaluation points through `ctx.log`, and returns the
    final figures for `summary.json` (at least `episodes` and `env_steps`, plus the env's metrics).
    """

    name: str
    envs: Mapping[str, tuple[str, ...]]  # env family -> reward settings supported
    config: type  # a dataclass whose field defaults are the algorithm's defaults
    train: Callable[[RunContext], dict[str, Any]]
    budget_units: tuple[str, ...] = ("episodes",)
    default_budget: int = 100
    default_eval_every: int | None = None  # in budget units; None: once, at the end
    default_eval_episodes: int | None = None  # None: the algorithm does not take it
    description: str = ""
    # Whether `train` can continue from `ctx.resume` (its own last `ctx.checkpoint`), and whether the
    # continued run is bit-identical to an uninterrupted one (A3C's is not: its workers start new episodes).
    resumable: bool = False
    resume_exact: bool = True
    # Checks of a config beyond its types (files it names, values that must agree), run before any
    # run starts; raises harness.errors.InputError with one sentence.
    validate: Callable[[Any], None] | None = None
    # The per-step states (`rec.state` names) its rollouts log, drawn together in the recording's
    # state timeline (Fetch: the active behaviour; the temporal cortex adds the scripted phase).
    rollout_states: tuple[str, ...] = ("behaviour",)
    # Other runs this one needs, by name (the temporal cortex: a finished bc-separate-freeze run):
    # `needs(spec, config)` gives their specs; the runner runs them first, into the same store, and
    # hands them over as `ctx.needs[name]`. None, or an empty dict: the run needs no other run.
    needs: Callable[[RunSpec, Any], dict[str, RunSpec]] | None = None
    # Config defaults of its own per env family, over the dataclass's and under a spec's config (A3C on
    # CartPole: another learning rate than on Mario); they are in the resolved config, so in the run id.
    env_config: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    # What a run reserves while it runs, from its resolved spec and config (`Resources`: its processes, and
    # its GPU share under `--device cuda`). None: 1 CPU, and 1 GPU under cuda (the harness cannot tell
    # whether the plugin uses the device, so it keeps the GPU to itself).
    resources: Callable[[RunSpec, Any], Resources] | None = None


@dataclass(frozen=True)
class Dependency:
    """A finished run that another run needs: its folder holds its checkpoint.pt."""

    run_id: str
    folder: Path
    summary: dict[str, Any]

    @property
    def checkpoint(self) -> Path:
        return self.folder / CHECKPOINT


@dataclass
class RunContext:
    """Everything a plugin needs for one run."""

    spec: RunSpec  # resolved: every field and config key filled in
    config: Any  # an instance of the algorithm's config dataclass
    run_dir: Path
    metrics: MetricsLog
    device: str = "cpu"
    resume: dict[str, Any] | None = None  # this run's last checkpoint, when an unfinished run continues
    recording: Recording | None = None  # the run's recording.rrd (None: recording off)
    needs: dict[str, Dependency] = field(default_factory=dict)  # the finished runs `Algorithm.needs` named
    progress: ProgressFile | None = None  # the run's progress.json, for the sweep's live display
    cpu: CpuClock | None = None  # the run's CPU time, carried in its checkpoints (None: resumed from one without it)

    def tick(self, done: int) -> None:
        """Report `done` budget units (episodes or steps) so far; cheap to call every episode."""
        if self.progress is not None:
            self.progress.update(done)

    @property
    def budget(self) -> int:
        """The run's budget, in `spec.budget`'s unit (a resolved spec always has one)."""
        amount = self.spec.budget[1]
        assert amount is not None, "RunContext.spec is resolved"
        return amount

    @property
    def eval_every(self) -> int:
        """Budget units between evaluation points (the whole budget when the spec gives none)."""
        return self.spec.eval_every or self.budget

    @property
    def eval_episodes(self) -> int:
        """Episodes per evaluation point; only for algorithms that take it (`default_eval_episodes`)."""
        if self.spec.eval_episodes is None:
            raise ValueError(f"{self.spec.algorithm} takes no eval_episodes")
        return self.spec.eval_episodes

    def log(self, **row: Any) -> None:
        """Record one evaluation point: a row of metrics.csv, and its figures as time series."""
        self.metrics.log(row)
        if self.recording is not None:
            self.recording.row(self.metrics.rows[-1])
        if self.progress is not None:
            self.progress.row(self.metrics.rows[-1])

    def rollout(self, index: int, *, episode: int, env_step: int, note: str = "") -> Rollout | NullRollout:
        """A recorder for evaluation episode `index` of the evaluation point in progress (the one the
        next `ctx.log` reports), at training progress `episode` / `env_step`.

        Use it as `with ctx.rollout(j, episode=..., env_step=...) as rec:` around the episode; per
        step call `rec.point3d / scalar / scalars / state / text / image / image_stack`, then
        `rec.next()`. Only the first few episodes of an evaluation point are recorded (the run's
        `record_rollouts`); for the others, and with recording off, `rec.active` is False and every
        call does nothing. Recording only reads values: it must never draw from an RNG the run uses.
        """
        if self.recording is None:
            return NULL_ROLLOUT
        return self.recording.rollout(index, len(self.metrics.rows), episode, env_step, note)

    def checkpoint(self, state: dict[str, Any]) -> None:
        """Save the state to continue from after a crash: `ctx.resume` gets it back on the rerun.

        The metrics rows written so far, the wall time and the CPU time are saved with it, so a resumed
        run's metrics.csv, wall_s and busy_s carry on where the checkpoint left them.
        """
        meta: dict[str, Any] = {"run_id": self.run_dir.name, "metrics_rows": len(self.metrics.rows), "wall_s": self.metrics.elapsed()}
        if self.cpu is not None:
            meta["cpu_s"] = list(self.cpu.spent())
        if self.recording is not None:
            meta["rollout_frame"] = self.recording.frame  # the resumed run's recording continues the frame count
        save_checkpoint(self.run_dir / CHECKPOINT, {**state, "resume_meta": meta})

    def write_text(self, name: str, text: str) -> Path:
        """A file of the run's own (e.g. sequences.json) in its run folder, written atomically."""
        path = self.run_dir / name
        atomic_write_text(path, text)
        return path


def save_checkpoint(path: Path, data: dict[str, Any]) -> None:
    """A dict of plain values and tensors, written atomically (harness/checkpoint.py)."""
    from harness import checkpoint  # torch, imported when a run saves, not when plugins are listed

    checkpoint.save(path, data)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A checkpoint read back with `weights_only=True`; an unreadable one is an InputError."""
    from harness import checkpoint

    return checkpoint.load(path)


INPUT_FILE = "input_file"  # dataclass field metadata: this config key names a file the run reads
ADDED = "added"  # dataclass field metadata: a field added after runs were stored (see `added_field`)


def added_field(default: Any) -> Any:
    """A config field added to an algorithm after runs of it were stored: while it is at `default`,
    it is left out of the resolved spec and so of the run id, and the stored runs keep theirs (a
    stored run's spec lacks the key, and reads it back as the default)."""
    return field(default=default, metadata={ADDED: True})


def input_file(help_default: str = "") -> Any:
    """A config field naming a file the run reads (a checkpoint, or a run folder for its checkpoint.pt):
    its content's sha256 enters the run id, so a file replaced at the same path is a new run."""
    return field(default=help_default, metadata={INPUT_FILE: True})


# Episode seeds. Training and evaluation seeds are disjoint by construction (even / odd), and runs
# with different seeds draw from disjoint blocks, so no two episodes of a sweep share a seed.
SEED_BLOCK = 10_000_000


def train_seed(run_seed: int, episode: int) -> int:
    return run_seed * SEED_BLOCK + 2 * episode


def eval_seed(run_seed: int, episode: int) -> int:
    return run_seed * SEED_BLOCK + 2 * episode + 1
