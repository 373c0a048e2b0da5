"""A note before runs whose budget is far beyond the thesis's: how long the store's own complete runs
of the same algorithm and env say they will take on this machine.

Only a note: a budget up to MAX_BUDGET runs if asked (harness/resolve.py refuses beyond it).
"""

from __future__ import annotations

import statistics
from pathlib import Path

from harness.envs import FAMILIES
from harness.results import stored_runs
from harness.spec import RunSpec

FAR_BEYOND = 10  # a budget this many times the thesis's gets a note


def _duration(seconds: float) -> str:
    for unit, size in (("days", 86400.0), ("hours", 3600.0), ("minutes", 60.0)):
        if seconds >= 2 * size:
            value = seconds / size
            return f"{value:.1f} {unit}" if value < 10 else f"{value:.0f} {unit}"
    return f"{seconds:.0f} s"


def seconds_per_unit(root: Path, algorithm: str, env: str, unit: str) -> tuple[float, int] | None:
    """Median wall seconds per budget unit over the store's complete runs of (algorithm, env)
    budgeted in `unit`, and how many runs that is; None when it holds none."""
    if not (root / "runs").is_dir():
        return None
    rates = []
    for r in stored_runs(root):
        ran_unit, ran = r.budget
        wall = r.summary.get("wall_s")
        if r.status == "complete" and r.cell[:2] == (algorithm, env) and ran_unit == unit and ran and isinstance(wall, (int, float)):
            rates.append(float(wall) / ran)
    return (statistics.median(rates), len(rates)) if rates else None


def budget_notes(specs: list[RunSpec], root: Path) -> list[str]:
    """One sentence per (algorithm, env, budget) far beyond the thesis's budget for that env, with the
    time the store's runs predict; nothing for budgets within FAR_BEYOND times the thesis's."""
    notes = []
    for algorithm, env, unit, budget in dict.fromkeys((s.algorithm, s.env, *s.budget) for s in specs):
        family = FAMILIES.get(env)
        if family is None or family.thesis_budget is None or budget is None:
            continue
        thesis_unit, thesis = family.thesis_budget
        if unit != thesis_unit or budget < FAR_BEYOND * thesis:
            continue
        rate = seconds_per_unit(root, algorithm, env, unit)
        if rate is None:
            eta = f"{root} holds no complete {algorithm} run on {env} to estimate its time from"
        else:
            eta = f"about {_duration(rate[0] * budget)} a run on this machine, at the pace of the {rate[1]} complete one(s) in {root}"
        notes.append(f"note: {algorithm} on {env}: {budget:,} {unit} is {budget / thesis:,.0f}x the thesis's {thesis:,}; {eta}")
    return notes
