"""The plugin contract: what an algorithm declares, what it is handed, what it returns.

A plugin module imports this file (and the env adapters) only: never the runner or the CLI.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from harness.spec import RunSpec
    from harness.telemetry import MetricsLog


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
    # Whether `train` can continue from `ctx.resume` (its own last `ctx.checkpoint`) bit for bit.
    resumable: bool = False
    # Checks of a config beyond its types (files it names, values that must agree), run before any
    # run starts; raises harness.errors.InputError with one sentence.
    validate: Callable[[Any], None] | None = None


@dataclass
class RunContext:
    """Everything a plugin needs for one run."""

    spec: RunSpec  # resolved: every field and config key filled in
    config: Any  # an instance of the algorithm's config dataclass
    run_dir: Path
    metrics: MetricsLog
    device: str = "cpu"
    resume: dict[str, Any] | None = None  # this run's last checkpoint, when an unfinished run continues

    def log(self, **row: Any) -> None:
        """Record one evaluation point (a row of metrics.csv)."""
        self.metrics.log(row)

    def checkpoint(self, state: dict[str, Any]) -> None:
        """Save the state to continue from after a crash: `ctx.resume` gets it back on the rerun.

        The metrics rows written so far and the wall time are saved with it, so a resumed run's
        metrics.csv and wall_s carry on where the checkpoint left them.
        """
        from harness import checkpoint

        meta = {"run_id": self.run_dir.name, "metrics_rows": len(self.metrics.rows), "wall_s": self.metrics.elapsed()}
        checkpoint.save(self.run_dir / checkpoint.CHECKPOINT, {**state, "resume_meta": meta})


# Episode seeds. Training and evaluation seeds are disjoint by construction (even / odd), and runs
# with different seeds draw from disjoint blocks, so no two episodes of a sweep share a seed.
SEED_BLOCK = 10_000_000


def train_seed(run_seed: int, episode: int) -> int:
    return run_seed * SEED_BLOCK + 2 * episode


def eval_seed(run_seed: int, episode: int) -> int:
    return run_seed * SEED_BLOCK + 2 * episode + 1
