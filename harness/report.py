"""Tables, statistics, figures and the thesis comparison, from the results store only.

Numbers carry where they came from: every table row names its runs, REPORT.md the profile, seeds,
package versions and git commits found in the runs' spec.json. Intervals are 95% percentile
bootstraps over seeds with a fixed generator seed, so the same store always gives the same report.
"""

from __future__ import annotations

import csv
import io
import json
import math
import tomllib
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from harness import registry as registry_mod
from harness.errors import InputError
from harness.spec import PROFILES, Experiment, RunSpec, builtin_experiments, cell_prefix, load_experiment, resolve, run_id
from harness.store import FAILED, METRICS, SPEC, Store, atomic_write_text

BOOTSTRAP_SEED = 12345
RESAMPLES = 9999
CURVE_RESAMPLES = 1999
THESIS = resources.files("baselines") / "thesis.toml"

# Headline figures per env family, in table order; other numeric summary fields go in the per-run table only.
HEADLINE = {"fetch-pick-place": ("success_rate", "episodes"), "mario-1-1": ("progress_mean", "progress_max", "flag_rate", "env_steps")}
PER_RUN_FIRST = ("run_id", "algorithm", "env", "reward", "seed", "budget_unit", "budget", "status")
PER_RUN_LAST = ("wall_s", "error")
AGGREGATE_COLUMNS = (
    "algorithm", "env", "reward", "budget_unit", "budget", "metric", "n_seeds", "mean", "ci_low", "ci_high", "iqm",
    "values", "n_failed", "n_missing", "not_complete",
)  # fmt: skip
CLAIM_COLUMNS = (
    "claim", "section", "figure", "text", "metric", "budget", "rule", "thesis", "ours", "ci_low", "ci_high",
    "n_seeds", "verdict", "why",
)  # fmt: skip
VERDICTS = ("reproduced", "not reproduced", "inconclusive", "inconclusive at this budget")


# ---------------------------------------------------------------- statistics


@dataclass(frozen=True)
class Estimate:
    """A mean over seeds with its 95% interval (nan when fewer than two values)."""

    mean: float
    low: float
    high: float
    n: int


def _ci(data: tuple[np.ndarray, ...], statistic: Any, resamples: int) -> tuple[float, float]:
    if min(len(d) for d in data) < 2:
        return math.nan, math.nan
    res = stats.bootstrap(
        data, statistic, n_resamples=resamples, method="percentile", confidence_level=0.95, rng=np.random.default_rng(BOOTSTRAP_SEED)
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def mean_ci(values: Sequence[float], resamples: int = RESAMPLES) -> Estimate:
    """Mean over seeds and its percentile-bootstrap interval (fixed generator: the same every run)."""
    x = np.asarray(values, dtype=float)
    if len(x) == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    low, high = _ci((x,), np.mean, resamples)
    return Estimate(float(x.mean()), low, high, len(x))


def _mean_difference(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(a, axis=axis) - np.mean(b, axis=axis)


def difference_ci(a: Sequence[float], b: Sequence[float]) -> Estimate:
    """mean(a) - mean(b), each group's seeds resampled on their own (a stratified bootstrap)."""
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if len(x) == 0 or len(y) == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    low, high = _ci((x, y), _mean_difference, RESAMPLES)
    return Estimate(float(x.mean() - y.mean()), low, high, min(len(x), len(y)))


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean (rliable's robust aggregate): the mean of the middle 50%; the mean below 4 values."""
    x = np.asarray(values, dtype=float)
    return float(stats.trim_mean(x, 0.25)) if len(x) else math.nan


# ---------------------------------------------------------------- reading the store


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

    @property
    def cell(self) -> tuple[str, str, str]:
        return self.spec["algorithm"], self.spec["env"], self.spec["reward"]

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


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def stored_runs(root: Path) -> list[Run]:
    """Every run folder in the store with a readable spec.json, with its status."""
    store = Store(root)
    if not store.runs.is_dir():
        raise InputError(f"{root} is not a results folder (it has no runs/ folder)")
    runs = []
    for folder in sorted(p for p in store.runs.iterdir() if p.is_dir()):
        doc = _json(folder / SPEC)
        if not isinstance(doc, dict) or not isinstance(doc.get("spec"), dict):
            continue
        summary, problem = store.verify(folder.name)
        failed = _json(folder / FAILED)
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


def _expected(exp: Experiment, profile: str, reg: registry_mod.Registry) -> list[tuple[RunSpec, str | None]]:
    """(template with seed 0, resolved run id for seed 0 or None) per grid cell of the profile."""
    out = []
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
    candidates = [profile] if profile else sorted(order, key=lambda p: p != exp.default_profile)
    best: tuple[int, str, list[tuple[RunSpec, RunSpec | None]], list[Run]] | None = None
    for name in candidates:
        if name not in exp.profiles:
            raise InputError(f"experiment {exp.name} has no profile {name!r}; profiles: {', '.join(exp.profiles)}")
        expected = _expected(exp, name, reg)
        found = [r for r in runs if any(_matches(t, res, r.spec, r.run_id) for t, res in expected)]
        if best is None or len(found) > best[0]:
            best = (len(found), name, expected, found)
    assert best is not None
    count, name, expected, found = best
    if not count:
        where = "no runs" if not runs else f"no runs of experiment {exp.name} (its {len(runs)} runs belong to other experiments or budgets)"
        raise InputError(f"results folder {root} holds {where}")
    by_key = {(r.cell, r.spec["seed"]): r for r in found}
    n_seeds = max(exp.seeds, 1 + max(r.spec["seed"] for r in found))
    complete: list[Run] = []
    for template, resolved in expected:
        cell = (template.algorithm, template.env, template.reward)
        for seed in range(n_seeds):
            if (cell, seed) in by_key:
                complete.append(by_key[(cell, seed)])
                continue
            base = resolved.to_dict() if resolved else template.to_dict()
            spec = {**base, "seed": seed}
            rid = run_id(RunSpec(**spec)) if resolved else f"{cell_prefix(template.algorithm, template.env, template.reward)}{seed}_?"
            complete.append(Run(rid, spec, "missing"))
    matched_by = "run id" if all(res is not None for _, res in expected) else "settings"
    cells = list(dict.fromkeys((t.algorithm, t.env, t.reward) for t, _ in expected))
    return ExperimentRuns(exp, name, complete, matched_by, cells)


# ---------------------------------------------------------------- tables


def _fmt(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, float):
        return str(int(value)) if value.is_integer() and abs(value) < 1e15 else f"{value:.4g}"
    return str(value)


def to_csv(rows: list[dict[str, Any]], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    writer.writerows([{c: _fmt(r.get(c)) for c in columns} for r in rows])
    return buf.getvalue()


def to_markdown(rows: list[dict[str, Any]], columns: Sequence[str]) -> str:
    def cell(value: Any) -> str:
        return _fmt(value).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(columns) + " |", "| " + " | ".join("---" for _ in columns) + " |"]
    lines += ["| " + " | ".join(cell(r.get(c)) for c in columns) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def per_run_rows(er: ExperimentRuns) -> tuple[list[dict[str, Any]], list[str]]:
    """One row per expected run: spec, status, every scalar summary figure, or why it is not complete."""
    rows = []
    for r in er.runs:
        unit, budget = r.budget
        row: dict[str, Any] = {"run_id": r.run_id, "algorithm": r.cell[0], "env": r.cell[1], "reward": r.cell[2], "seed": r.spec["seed"]}
        row |= {"budget_unit": unit, "budget": budget, "status": r.status, "error": r.error}
        row |= {k: v for k, v in r.summary.items() if k not in row and k != "metrics_sha256" and not isinstance(v, (dict, list))}
        rows.append(row)
    keys = {k for row in rows for k in row}
    headline = [m for fam in HEADLINE.values() for m in fam if m in keys]
    columns = list(PER_RUN_FIRST) + list(dict.fromkeys(headline))
    columns += sorted(keys - set(columns) - set(PER_RUN_LAST)) + list(PER_RUN_LAST)
    return rows, columns


def _cell_runs(er: ExperimentRuns, cell: tuple[str, str, str]) -> list[Run]:
    return [r for r in er.runs if r.cell == cell]


def _values(runs: list[Run], metric: str) -> list[float]:
    return [float(r.summary[metric]) for r in runs if r.status == "complete" and isinstance(r.summary.get(metric), (int, float))]


def aggregate_rows(er: ExperimentRuns) -> list[dict[str, Any]]:
    """One row per cell and headline figure: mean, interval, IQM over complete seeds; the rest listed."""
    rows = []
    for cell in er.cells:
        runs = _cell_runs(er, cell)
        unit, budget = runs[0].budget
        metrics = HEADLINE.get(cell[1]) or sorted({k for r in runs for k, v in r.summary.items() if isinstance(v, (int, float))})
        not_complete = "; ".join(
            f"s{r.spec['seed']} {r.status}" + (f" ({r.error})" if r.error else "") for r in runs if r.status != "complete"
        )
        for metric in metrics:
            vals = _values(runs, metric)
            if not vals and metric not in {k for r in runs for k in r.summary}:
                continue
            est = mean_ci(vals)
            rows.append(
                {
                    "algorithm": cell[0], "env": cell[1], "reward": cell[2], "budget_unit": unit, "budget": budget, "metric": metric,
                    "n_seeds": est.n, "mean": est.mean, "ci_low": est.low, "ci_high": est.high, "iqm": iqm(vals) if vals else math.nan,
                    "values": " ".join(_fmt(v) for v in vals),
                    "n_failed": sum(r.status in ("failed", "damaged") for r in runs),
                    "n_missing": sum(r.status in ("missing", "unfinished") for r in runs), "not_complete": not_complete,
                }
            )  # fmt: skip
    return rows


# ---------------------------------------------------------------- claims


@dataclass(frozen=True)
class Claim:
    id: str
    experiment: str
    section: str
    figure: str
    text: str
    algorithm: str
    reward: str
    metric: str
    rule: str
    thesis: Any
    budget_unit: str
    budget: int
    tolerance: float = 0.0
    threshold: float = 0.0
    margin: float = 0.0
    than: tuple[str, str] | None = None  # (algorithm, reward) of the cell compared with
    early: bool = False
    min_seeds: int = 2
    source: str = ""  # where the number comes from when it is not the thesis text (the author's public code)


RULES = ("value", "at_least", "at_most", "greater", "not_greater")
_CLAIM_KEYS = {f.name for f in Claim.__dataclass_fields__.values()} - {"budget_unit"}


def parse_claims(text: str, source: str) -> list[Claim]:
    """The claims of baselines/thesis.toml, validated: unknown keys and rules are errors."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"claims file {source} is not valid TOML ({exc})") from None
    claims = []
    for i, raw in enumerate(data.get("claims", [])):
        where = f"claim {raw.get('id', i + 1)} of {source}"
        unknown = sorted(set(raw) - _CLAIM_KEYS)
        if unknown:
            raise InputError(f"unknown key {unknown[0]!r} in {where}")
        if raw.get("rule") not in RULES:
            raise InputError(f"{where} has rule {raw.get('rule')!r}; rules: {', '.join(RULES)}")
        budget = raw.get("budget")
        if not isinstance(budget, dict) or len(budget) != 1 or next(iter(budget)) not in ("episodes", "steps"):
            raise InputError(f"{where} needs budget = {{ episodes = N }} or {{ steps = N }}")
        than = raw.get("than")
        if (raw["rule"] in ("greater", "not_greater")) != (than is not None):
            raise InputError(f"{where}: rules greater and not_greater (and only they) need 'than'")
        try:
            unit, amount = next(iter(budget.items()))
            claims.append(
                Claim(
                    **{k: v for k, v in raw.items() if k not in ("budget", "than")},
                    budget_unit=unit,
                    budget=amount,
                    than=(than["algorithm"], than["reward"]) if than else None,
                )
            )
        except (TypeError, KeyError) as exc:
            raise InputError(f"{where} is incomplete ({exc})") from None
    return claims


def load_claims(path: Any = THESIS) -> list[Claim]:
    """The thesis's claims (baselines/thesis.toml, shipped with the package)."""
    return parse_claims(path.read_text(encoding="utf-8"), "baselines/thesis.toml" if path is THESIS else str(path))


@dataclass(frozen=True)
class Verdict:
    claim: Claim
    ours: Estimate
    verdict: str
    why: str


def _find_cell(er: ExperimentRuns, algorithm: str, reward: str) -> list[Run]:
    return [r for r in er.runs if r.cell[0] == algorithm and r.cell[2] == reward]


def _decide(rule: str, est: Estimate, claim: Claim) -> tuple[str, str]:
    lo, hi = est.low, est.high
    ours = f"[{lo:.3g}, {hi:.3g}]"
    if rule == "value":
        band_lo, band_hi = claim.thesis - claim.tolerance, claim.thesis + claim.tolerance
        band = f"{claim.thesis:g} +- {claim.tolerance:g}"
        if band_lo <= lo and hi <= band_hi:
            return "reproduced", f"interval {ours} lies inside {band}"
        if hi < band_lo or lo > band_hi:
            return "not reproduced", f"interval {ours} lies outside {band}"
        return "inconclusive", f"interval {ours} straddles the edge of {band}"
    if rule == "at_least":
        t = claim.threshold
        if lo >= t:
            return "reproduced", f"interval {ours} is at or above {t:g}"
        if hi < t:
            return "not reproduced", f"interval {ours} is below {t:g}"
        return "inconclusive", f"interval {ours} contains {t:g}"
    if rule == "at_most":
        t = claim.threshold
        if hi <= t:
            return "reproduced", f"interval {ours} is at or below {t:g}"
        if lo > t:
            return "not reproduced", f"interval {ours} is above {t:g}"
        return "inconclusive", f"interval {ours} contains {t:g}"
    m = claim.margin
    other = f"{claim.than[0]} ({claim.than[1]})" if claim.than else ""
    if rule == "greater":
        if lo > m:
            return "reproduced", f"difference to {other} {ours} is above {m:g}"
        if hi <= m:
            return "not reproduced", f"difference to {other} {ours} is not above {m:g}"
        return "inconclusive", f"difference to {other} {ours} contains {m:g}"
    if hi <= m:
        return "reproduced", f"difference to {other} {ours} is not above {m:g}"
    if lo > m:
        return "not reproduced", f"difference to {other} {ours} is above {m:g}"
    return "inconclusive", f"difference to {other} {ours} contains {m:g}"


def judge(claim: Claim, er: ExperimentRuns) -> Verdict:
    """Apply the claim's rule to the stored runs; why says which numbers decided it."""
    nan = Estimate(math.nan, math.nan, math.nan, 0)
    cells = [(claim.algorithm, claim.reward)] + ([claim.than] if claim.than else [])
    groups = []
    for algorithm, reward in cells:
        runs = _find_cell(er, algorithm, reward)
        if not runs:
            return Verdict(claim, nan, "inconclusive", f"the experiment has no {algorithm} ({reward}) runs under profile {er.profile}")
        vals = _values(runs, claim.metric)
        if len(vals) < claim.min_seeds:
            why = f"{algorithm} ({reward}) has {len(vals)} complete run(s) with {claim.metric} of {len(runs)}; needs {claim.min_seeds}"
            return Verdict(claim, mean_ci(vals), "inconclusive", why)
        groups.append((runs, vals))
    est = difference_ci(groups[0][1], groups[1][1]) if claim.than else mean_ci(groups[0][1])
    verdict, why = _decide(claim.rule, est, claim)
    unit, budget = groups[0][0][0].budget
    short = [f"{r[0][0].cell[0]} ran {r[0][0].budget[1]} {r[0][0].budget[0]}" for r in groups if r[0][0].budget[1] < claim.budget]
    if unit != claim.budget_unit:
        return Verdict(claim, est, "inconclusive", f"runs are budgeted in {unit}, the claim in {claim.budget_unit}; {why}")
    if short and not (claim.early and verdict == "reproduced"):
        why = f"{'; '.join(short)}, the claim is about {claim.budget} {claim.budget_unit}; {why}"
        return Verdict(claim, est, "inconclusive at this budget", why)
    return Verdict(claim, est, verdict, why)


def claim_rows(verdicts: list[Verdict]) -> list[dict[str, Any]]:
    rows = []
    for v in verdicts:
        c = v.claim
        rows.append(
            {
                "claim": c.id, "section": c.section, "figure": c.figure, "text": c.text, "metric": c.metric,
                "budget": f"{c.budget} {c.budget_unit}", "rule": c.rule, "thesis": c.thesis, "ours": v.ours.mean,
                "ci_low": v.ours.low, "ci_high": v.ours.high, "n_seeds": v.ours.n, "verdict": v.verdict, "why": v.why,
            }
        )  # fmt: skip
    return rows


# ---------------------------------------------------------------- figures


@dataclass(frozen=True)
class FigureLayout:
    """How an experiment's learning curves are drawn: which figure, against what, one panel per what."""

    x: str
    y: str
    xlabel: str
    ylabel: str
    panels: str  # "reward": one panel per reward setting; "compare": one panel per algorithm against `baseline`
    baseline: str | None = None  # drawn in every panel ("compare") or as a horizontal level ("reward")
    reference: tuple[str, str] | None = None  # (algorithm, reward) drawn as a horizontal line in every panel
    stages: bool = False  # mark stage boundaries (metrics.csv's stage column)


LAYOUTS = {
    "fig11": FigureLayout(
        "env_step", "progress_mean", "env steps", "progress (fraction of level 1-1)", "reward", reference=("random", "none")
    ),
    "fig12": FigureLayout("episode", "success_rate", "training episodes", "success rate", "compare", baseline="bc-e2e", stages=True),
    # the sequencer's training episodes (its behaviours' own BC episodes come before and are not on the axis); bc-e2e's final
    # success after its 20000 episodes as the reference level
    "cortex": FigureLayout(
        "episode", "success_rate", "sequencer training episodes", "success rate", "reward", reference=("bc-e2e", "sparse")
    ),
}
STAGE_STYLES = {"manipulate": ("dimgrey", "--"), "retract": ("black", ":")}


def _layout(er: ExperimentRuns) -> FigureLayout:
    if er.experiment.name in LAYOUTS:
        return LAYOUTS[er.experiment.name]
    metric = HEADLINE.get(er.cells[0][1], ("success_rate",))[0]
    return FigureLayout("episode", metric, "episodes", metric, "reward")


def curve(runs: list[Run], x: str, y: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean and 95% interval over seeds on the union of evaluation points; each seed interpolated
    inside its own range only (seeds stop at different points when stages end early)."""
    series = []
    for r in runs:
        m = r.metrics()
        if m.empty or x not in m or y not in m:
            continue
        if "stage" in m:
            m = m[m["stage"] != "final"]
        m = m.dropna(subset=[y]).groupby(x, as_index=False)[y].last()
        series.append((m[x].to_numpy(float), m[y].to_numpy(float)))
    if not series:
        return (np.array([]),) * 4
    grid = np.unique(np.concatenate([s[0] for s in series]))
    table = np.full((len(series), len(grid)), np.nan)
    for i, (xs, ys) in enumerate(series):
        inside = (grid >= xs[0]) & (grid <= xs[-1])
        table[i, inside] = np.interp(grid[inside], xs, ys)
    mean, low, high = (np.full(len(grid), np.nan) for _ in range(3))
    for j in range(len(grid)):
        col = table[:, j][~np.isnan(table[:, j])]
        est = mean_ci(col, CURVE_RESAMPLES)
        mean[j], low[j], high[j] = est.mean, est.low, est.high
    return grid, mean, low, high


def _stage_boundaries(runs: list[Run], x: str) -> list[tuple[str, float]]:
    """(stage, x where it began) for every seed: the first evaluation point of each later stage."""
    marks = []
    for r in runs:
        m = r.metrics()
        if m.empty or "stage" not in m:
            continue
        m = m[m["stage"] != "final"]
        previous = None
        for stage, at in zip(m["stage"], m[x], strict=True):
            if previous is not None and stage != previous:
                marks.append((str(stage), float(at)))
            previous = stage
    return marks


def _draw(ax: Any, runs: list[Run], layout: FigureLayout, label: str, colour: str) -> None:
    grid, mean, low, high = curve(runs, layout.x, layout.y)
    if not len(grid):
        ax.text(0.5, 0.5, f"{label}: no complete runs", transform=ax.transAxes, ha="center")
        return
    n = sum(r.status == "complete" for r in runs)
    ax.plot(grid, mean, color=colour, label=f"{label} (n={n})")
    ax.fill_between(grid, low, high, color=colour, alpha=0.2, linewidth=0)
    finals = [(r.summary.get("episodes" if layout.x == "episode" else "env_steps"), r.summary.get(layout.y)) for r in runs]
    finals = [(a, b) for a, b in finals if isinstance(a, (int, float)) and isinstance(b, (int, float))]
    if finals and layout.stages:
        ax.scatter(
            *zip(*finals, strict=True), marker="*", s=60, color=colour, zorder=3, label=f"{label}: final, every behaviour (per seed)"
        )


def write_figures(er: ExperimentRuns, folder: Path) -> list[Path]:
    """The experiment's figure (PNG, Agg backend): one panel per reward setting or per compared algorithm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    layout = _layout(er)
    if layout.panels == "compare":
        panels = [(c, [layout.baseline, c[0]]) for c in er.cells if c[0] != layout.baseline]
        titles = [f"{c[0]} vs {layout.baseline}" for c, _ in panels]
    else:
        rewards = list(dict.fromkeys(c[2] for c in er.cells))
        panels = [(r, [c[0] for c in er.cells if c[2] == r and (c[0], c[2]) != layout.reference]) for r in rewards]
        panels = [(r, algos) for r, algos in panels if algos]
        titles = [f"reward: {r}" for r, _ in panels]
    ncols = 2 if len(panels) == 4 else len(panels)
    nrows = math.ceil(len(panels) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 3.6 * nrows), sharey=True, squeeze=False)
    colours = dict(zip(dict.fromkeys(c[0] for c in er.cells), plt.rcParams["axes.prop_cycle"].by_key()["color"] * 4, strict=False))
    for ax, (key, algos), title in zip(axes.flat, panels, titles, strict=True):
        reward = key[2] if layout.panels == "compare" else key
        for algo in algos:
            runs = [r for r in er.runs if r.cell[0] == algo and r.cell[2] == reward]
            _draw(ax, runs, layout, algo, colours[algo])
            if layout.stages and algo != layout.baseline:
                seen = set()
                for stage, at in _stage_boundaries(runs, layout.x):
                    lbl = f"{stage} begins (per seed)" if stage not in seen else None
                    colour, style = STAGE_STYLES.get(stage, ("grey", "-."))
                    ax.axvline(at, color=colour, linestyle=style, linewidth=0.8, label=lbl)
                    seen.add(stage)
        if layout.reference:
            ref = _values(_find_cell(er, *layout.reference), layout.y)
            if ref:
                est = mean_ci(ref)
                ax.axhline(est.mean, color="black", linestyle="--", linewidth=1, label=f"{layout.reference[0]}, final (n={est.n})")
                if est.n >= 2:
                    ax.axhspan(est.low, est.high, color="black", alpha=0.08, linewidth=0)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(layout.xlabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    for row in axes:
        row[0].set_ylabel(layout.ylabel)
    fig.suptitle(f"{er.experiment.name} ({er.profile} profile): mean over seeds, 95% bootstrap band", fontsize=10)
    fig.tight_layout()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{er.experiment.name}.png"
    tmp = folder / f".{path.name}.tmp.png"
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return [path]


# ---------------------------------------------------------------- provenance and REPORT.md


def provenance_lines(er: ExperimentRuns) -> list[str]:
    """Where the numbers came from: budgets, seeds, versions, commits, machines of the complete runs."""
    done = [r for r in er.runs if r.status == "complete"]
    budgets = Counter(f"{r.cell[0]}: {r.budget[1]} {r.budget[0]}" for r in er.runs)
    versions = Counter(", ".join(f"{k} {v}" for k, v in sorted((r.provenance.get("packages") or {}).items())) for r in done)
    commits = Counter(f"{r.provenance.get('git_commit')}" + (" (dirty)" if r.provenance.get("git_dirty") else "") for r in done)
    pythons = Counter(f"python {r.provenance.get('python')} on {r.provenance.get('platform')}" for r in done)
    seeds = sorted({r.spec["seed"] for r in er.runs})
    lines = [
        f"- profile `{er.profile}`; seeds {', '.join(map(str, seeds))}; {len(done)} of {len(er.runs)} runs complete "
        f"(runs matched to the experiment by {er.matched_by})",
        "- budgets: " + "; ".join(sorted(budgets)),
    ]
    lines += [f"- versions ({n} runs): {v}" for v, n in sorted(versions.items())]
    lines += [f"- git commit ({n} runs): `{c}`" for c, n in sorted(commits.items())]
    lines += [f"- {p} ({n} runs)" for p, n in sorted(pythons.items())]
    return lines


def section(er: ExperimentRuns, aggregate: list[dict[str, Any]], verdicts: list[Verdict], figures: list[Path], root: Path) -> str:
    exp = er.experiment
    agg_cols = [c for c in AGGREGATE_COLUMNS if c not in ("env", "budget_unit")]
    parts = [f"## {exp.name}\n", f"{exp.description}\n", "### Provenance\n", "\n".join(provenance_lines(er)) + "\n"]
    if verdicts:
        tally = Counter(v.verdict for v in verdicts)
        parts += ["### Claims of the thesis\n", ", ".join(f"{n} {k}" for k, n in tally.items()) + ".\n"]
        sources = sorted({f"{v.claim.id}: {v.claim.source}" for v in verdicts if v.claim.source})
        if sources:
            parts.append("Not from the thesis text: " + "; ".join(sources) + ".\n")
        parts.append(to_markdown(claim_rows(verdicts), [c for c in CLAIM_COLUMNS if c not in ("section", "metric", "text")]))
    parts += ["### Results over seeds\n", to_markdown(aggregate, agg_cols)]
    bad = [r for r in er.runs if r.status != "complete"]
    parts.append("### Runs not complete\n")
    parts.append(
        to_markdown([{"run_id": r.run_id, "status": r.status, "error": r.error} for r in bad], ["run_id", "status", "error"])
        if bad
        else "None.\n"
    )
    parts += ["### Figures\n"] + [f"![{p.stem}]({p.relative_to(root).as_posix()})\n" for p in figures]
    parts.append(f"Tables: `tables/{exp.name}/per_run.csv`, `aggregate.csv`, `claims.csv` (and `.md`).\n")
    return "\n".join(parts)


def report_experiment(root: Path, exp: Experiment, profile: str | None = None, claims: list[Claim] | None = None) -> list[Verdict]:
    """Write the experiment's tables, figure and REPORT.md section; returns the claims' verdicts."""
    store = Store(root)
    er = experiment_runs(root, exp, profile)
    tables = store.table_dir(exp.name)
    rows, columns = per_run_rows(er)
    atomic_write_text(tables / "per_run.csv", to_csv(rows, columns))
    atomic_write_text(tables / "per_run.md", to_markdown(rows, columns))
    aggregate = aggregate_rows(er)
    atomic_write_text(tables / "aggregate.csv", to_csv(aggregate, AGGREGATE_COLUMNS))
    atomic_write_text(tables / "aggregate.md", to_markdown(aggregate, AGGREGATE_COLUMNS))
    claims = load_claims() if claims is None else claims
    verdicts = [judge(c, er) for c in claims if c.experiment == exp.name]
    atomic_write_text(tables / "claims.csv", to_csv(claim_rows(verdicts), CLAIM_COLUMNS))
    atomic_write_text(tables / "claims.md", to_markdown(claim_rows(verdicts), CLAIM_COLUMNS))
    figures = write_figures(er, root / "figures" / exp.name)
    atomic_write_text(tables / "report.md", section(er, aggregate, verdicts, figures, root))
    write_report_md(root)
    return verdicts


def write_report_md(root: Path) -> Path:
    """DIR/REPORT.md: every experiment's section found under DIR/tables, in name order."""
    sections = sorted((root / "tables").glob("*/report.md"))
    head = (
        "# rrlbench report\n\nBuilt by `rrlbench report` from the runs in this results folder only. Intervals: 95% percentile "
        f"bootstrap over seeds ({RESAMPLES} resamples, generator seed {BOOTSTRAP_SEED}); IQM: interquartile mean. "
        "Claims and their rules: `baselines/thesis.toml`.\n"
    )
    text = head + "\n" + "\n".join(s.read_text(encoding="utf-8") for s in sections)
    atomic_write_text(root / "REPORT.md", text)
    return root / "REPORT.md"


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
