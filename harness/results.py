"""Reading an experiment's runs from the results store: every expected cell x seed, found or missing.

Nothing here writes. A run's status says how far the store got with it: complete (its summary
verifies), failed, damaged, unfinished, or missing (expected by the experiment, not stored).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from harness import registry as registry_mod
from harness.atomic import read_json
from harness.errors import InputError
from harness.resolve import resolve
from harness.spec import PROFILES, Experiment, RunSpec, builtin_experiments, cell_prefix, load_experiment, run_id
from harness.store import FAILED, METRICS, SPEC, Store


@dataclass
class Run:
    """One expected run of an experiment, as the store holds it (or not)."""

    run_id: str
    spec: dict[str, Any]
    status: str  # complete, failed, unfinished, damaged, missing
    summary: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)
    error: str = ""
    folder: Path | None = None
    variant: str = ""  # the experiment's grid variant it belongs to (RunSpec.variant), where it has variants

    @property
    def cell(self) -> tuple[str, str, str]:
        """(label, env, reward): the label is the algorithm, or `algorithm:variant` for a grid variant."""
        algorithm = self.spec["algorithm"]
        return f"{algorithm}:{self.variant}" if self.variant else algorithm, self.spec["env"], self.spec["reward"]

    @property
    def budget(self) -> tuple[str, int | None]:
        if self.spec.get("steps") is not None:
            return "steps", self.spec["steps"]
        return "episodes", self.spec.get("episodes")

    def metrics(self) -> pd.DataFrame:
        """metrics.csv of a complete run (an empty frame otherwise)."""
        if self.status != "complete" or self.folder is None:
            return pd.DataFrame()
        return pd.read_csv(self.folder / METRICS)


def stored_runs(root: Path) -> list[Run]:
    """Every run folder in the store with a readable spec.json, with its status."""
    store = Store(root)
    if not store.runs.is_dir():
        raise InputError(f"{root} is not a results folder (it has no runs/ folder)")
    runs = []
    for folder in sorted(p for p in store.runs.iterdir() if p.is_dir()):
        doc = read_json(folder / SPEC)
        if not isinstance(doc, dict) or not isinstance(doc.get("spec"), dict):
            continue
        summary, problem = store.verify(folder.name)
        failed = read_json(folder / FAILED)
        if summary is not None:
            status, error = "complete", ""
        elif problem:
            status, error = "damaged", problem
        elif isinstance(failed, dict):
            status, error = "failed", str(failed.get("error", ""))
        else:
            status, error = "unfinished", ""
        runs.append(Run(folder.name, doc["spec"], status, summary or {}, doc.get("provenance", {}), error, folder))
    return runs


RATES = ("success_rate", "flag_rate", "progress_mean", "progress_max")  # fractions in [0, 1], beside any "<stage>_success"


def metric_bounds(metric: str) -> tuple[float, float] | None:
    """[0, 1] for a rate or fraction (success rates, stage successes, progress through a level): the
    range its intervals are cut to; None for counts and returns."""
    return (0.0, 1.0) if metric in RATES or metric.endswith("_success") else None


def complete_values(runs: list[Run], metric: str) -> list[float]:
    """The metric's summary figure of each complete run that has a numeric one, in run order."""
    return [float(r.summary[metric]) for r in runs if r.status == "complete" and isinstance(r.summary.get(metric), (int, float))]


CURVE_AXIS = {"episodes": "episode", "steps": "env_step"}  # the metrics.csv column a budget unit is counted in


def value_at_budget(run: Run, metric: str, unit: str, budget: int) -> tuple[float | None, bool]:
    """(the metric of a complete run after `budget` of `unit`, whether it was read off the run's curve).

    A run no longer than the budget (or stopped before it, or without the metric on its curve) gives
    its summary figure; a longer run gives its curve's last evaluation of the metric at or before the
    budget (None where it has none there), so that a run of 20000 episodes is not judged at 20000 for
    a claim about 5000."""
    value = run.summary.get(metric)
    summary = float(value) if run.status == "complete" and isinstance(value, (int, float)) else None
    ran_unit, ran = run.budget
    if summary is None or ran_unit != unit or ran is None or ran <= budget:
        return summary, False
    curve = run.metrics()
    axis = CURVE_AXIS[unit]
    if metric not in curve.columns or axis not in curve.columns:
        return summary, False
    if curve[axis].max() <= budget:
        return summary, False  # the run stopped (its schedule done) before the claim's budget
    upto = curve[(curve[axis] <= budget) & curve[metric].notna()]
    return (float(upto[metric].iloc[-1]) if len(upto) else None), True


def _template_matches(template: RunSpec, spec: dict[str, Any]) -> bool:
    """Whether a stored spec has every setting the profile gives (when the plugin is not installed here)."""
    for key in ("algorithm", "env", "reward", "episodes", "steps", "eval_every", "eval_episodes"):
        want = getattr(template, key)
        if want is not None and spec.get(key) != want:
            return False
    if template.episodes is not None and spec.get("steps") is not None:
        return False
    config = spec.get("config") or {}
    return all(config.get(k) == v for k, v in template.config.items())


@dataclass
class ExperimentRuns:
    """The runs of one experiment under one profile: every cell x seed, found or missing."""

    experiment: Experiment
    profile: str
    runs: list[Run]
    matched_by: str  # "run id" (plugins installed: exact) or "settings" (some plugin missing here)
    cells: list[tuple[str, str, str]]

    def find_cell(self, algorithm: str, reward: str, env: str = "") -> list[Run]:
        """The runs of the given algorithm and reward setting (on `env`, or any env where it is ''), in run order."""
        return [r for r in self.runs if r.cell[0] == algorithm and r.cell[2] == reward and env in ("", r.cell[1])]


def _expected(exp: Experiment, profile: str, reg: registry_mod.Registry) -> list[tuple[RunSpec, RunSpec | None]]:
    """(template with seed 0, resolved spec for seed 0 or None where it does not resolve here) per grid cell of the profile."""
    out: list[tuple[RunSpec, RunSpec | None]] = []
    for template in exp.runs(profile, seeds=1):
        try:
            resolved, _ = resolve(template, reg)
            out.append((template, resolved))
        except InputError:
            out.append((template, None))
    return out


def _matches(template: RunSpec, resolved: RunSpec | None, spec: dict[str, Any], run: str) -> bool:
    if (template.algorithm, template.env, template.reward) != (spec.get("algorithm"), spec.get("env"), spec.get("reward")):
        return False
    seed = spec.get("seed")
    if not isinstance(seed, int):
        return False
    if resolved is not None:
        return run_id(RunSpec(**{**resolved.to_dict(), "seed": seed})) == run
    return _template_matches(template, spec)


def experiment_runs(root: Path, exp: Experiment, profile: str | None = None, runs: list[Run] | None = None) -> ExperimentRuns:
    """The experiment's runs in the store, under the given profile or the one with most runs stored
    (on a tie, where two profiles name the same specs: the experiment's default profile, as
    `reproduce` without --profile would, then the larger budget)."""
    runs = stored_runs(root) if runs is None else runs
    reg = registry_mod.load()
    order = sorted(exp.profiles, key=lambda p: PROFILES.index(p) if p in PROFILES else -1, reverse=True)
    own = set(exp.reported_apart)  # chosen only by name
    shared = sorted((p for p in order if p not in own), key=lambda p: p != exp.default_profile) or order  # (all apart: any)
    candidates = [profile] if profile else shared
    best: tuple[int, str, list[tuple[RunSpec, RunSpec | None]], list[Run]] | None = None
    for name in candidates:
        if name not in exp.profiles:
            raise InputError(f"experiment {exp.name} has no profile {name!r}; profiles: {', '.join(exp.profiles)}")
        expected = _expected(exp, name, reg)
        found = []
        for r in runs:
            template = next((t for t, res in expected if _matches(t, res, r.spec, r.run_id)), None)
            if template is not None:
                found.append(dataclasses.replace(r, variant=template.variant) if template.variant else r)
        if best is None or len(found) > best[0]:
            best = (len(found), name, expected, found)
    assert best is not None
    count, name, expected, found = best
    if not count:
        where = "no runs" if not runs else f"no runs of experiment {exp.name} (its {len(runs)} runs belong to other experiments or budgets)"
        raise InputError(f"results folder {root} holds {where}")
    by_key = {(r.cell, r.spec["seed"]): r for r in found}
    prof = exp.profiles[name]
    n_seeds = max(prof.seeds or exp.seeds, 1 + max(r.spec["seed"] for r in found))  # the profile's seeds
    complete: list[Run] = []
    for template, resolved in expected:
        cell = (template.label, template.env, template.reward)
        cell_seeds = n_seeds
        if template.algorithm in prof.algorithm_seeds:  # an algorithm with seeds of its own in this profile
            cell_seeds = max([prof.algorithm_seeds[template.algorithm]] + [1 + s for c, s in by_key if c == cell])
        for seed in range(cell_seeds):
            if (cell, seed) in by_key:
                complete.append(by_key[(cell, seed)])
                continue
            base = resolved.to_dict() if resolved else template.to_dict()
            spec = {**base, "seed": seed}
            rid = run_id(RunSpec(**spec)) if resolved else f"{cell_prefix(template.algorithm, template.env, template.reward)}{seed}_?"
            # A folder of the run without a spec.json to match it by (deleted under its run): damaged, not missing.
            problem = Store(root).verify(rid)[1] if resolved else None
            status = "damaged" if problem else "missing"
            complete.append(Run(rid, spec, status, error=problem or "", variant=template.variant))
    matched_by = "run id" if all(res is not None for _, res in expected) else "settings"
    cells = list(dict.fromkeys((t.label, t.env, t.reward) for t, _ in expected))
    return ExperimentRuns(exp, name, complete, matched_by, cells)


def experiments_in(root: Path) -> list[Experiment]:
    """Built-in experiments with at least one run in the store (for `report` with no experiment)."""
    runs = stored_runs(root)
    found = []
    for name in builtin_experiments():
        exp = load_experiment(name)
        try:
            experiment_runs(root, exp, runs=runs)
        except InputError:
            continue
        found.append(exp)
    if not found:
        where = "no runs" if not runs else f"no runs of any built-in experiment ({', '.join(builtin_experiments())})"
        raise InputError(f"results folder {root} holds {where}")
    return found


# ---------------------------------------------------------------- run ids a command names (view, export)


def experiment_run_ids(name: str, store: Store, profile: str | None, seeds: int | None) -> dict[str, list[str]] | None:
    """The run ids of an experiment's specs that the store holds (every profile unless one is
    named), each with the profiles that name it, or None if `name` is no experiment."""
    try:
        exp = load_experiment(name)
    except InputError:
        if name.endswith(".toml"):
            raise
        return None
    reg = registry_mod.load()
    ids: dict[str, list[str]] = {}
    for prof in [profile] if profile else list(exp.profiles):
        for spec in exp.runs(prof, seeds):
            ids.setdefault(run_id(resolve(spec, reg)[0]), []).append(prof)
    found = {rid: profiles for rid, profiles in ids.items() if store.run_dir(rid).is_dir()}
    if not found:
        raise InputError(f"experiment {exp.name} has no runs in {store.runs}; run `rrlbench reproduce {name}` first")
    return found


def target_runs(target: str, store: Store, profile: str | None, seeds: int | None) -> tuple[bool, dict[str, list[str]]]:
    """(whether `target` is a run id, the run ids it names with their profiles): a run folder of
    the store, else an experiment's runs in it."""
    is_run = store.runs.is_dir() and Path(target).name == target and not target.startswith(".") and (store.runs / target).is_dir()
    runs = {target: []} if is_run else experiment_run_ids(target, store, profile, seeds)
    if runs is None:
        raise InputError(f"no run or experiment named {target!r} in {store.runs} (known experiments: {', '.join(builtin_experiments())})")
    return is_run, runs
