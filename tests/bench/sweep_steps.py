"""The env steps a store's Fetch runs played, training and evaluation: the work a sweep's physics limit is set by.

Every FetchPickAndPlace episode lasts `fetch.EPISODE_STEPS` (the env never terminates, its time limit
truncates), and each row of a run's metrics.csv is one evaluation of `eval_episodes` episodes (recorded
rollouts are among them, not extra), so a run played

    EPISODE_STEPS x (its training episodes + its metrics rows x eval_episodes)

env steps. tests/test_sweep_steps.py checks this against a count of every env step of real runs.
"""

from __future__ import annotations

from pathlib import Path

from harness.envs import fetch
from harness.results import Run, stored_runs


def run_env_steps(run: Run) -> int:
    """One complete Fetch run's env steps, training and evaluation."""
    if run.status != "complete" or run.spec["env"] != fetch.FAMILY:
        raise ValueError(f"{run.run_id} is {run.status} on {run.spec['env']}: only complete Fetch runs count")
    return fetch.EPISODE_STEPS * (int(run.summary["episodes"]) + len(run.metrics()) * int(run.spec["eval_episodes"]))


def per_algorithm(root: Path) -> dict[str, tuple[int, int, float]]:
    """{algorithm: (runs, their env steps, their summed wall_s)}: where a sweep's time went."""
    out: dict[str, tuple[int, int, float]] = {}
    for run in stored_runs(root):
        n, steps, wall = out.get(run.spec["algorithm"], (0, 0, 0.0))
        out[run.spec["algorithm"]] = (n + 1, steps + run_env_steps(run), wall + float(run.summary["wall_s"]))
    return out


def env_steps_played(root: Path) -> int:
    """The store's runs' env steps, training and evaluation; every run must be a complete Fetch run."""
    return sum(played for _, played, _ in per_algorithm(root).values())
