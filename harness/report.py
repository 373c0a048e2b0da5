"""Builds an experiment's report from the results store only: its tables, figure and REPORT.md section.

Numbers carry where they came from: every table row names its runs, REPORT.md the profile, seeds,
package versions and git commits found in the runs' spec.json. Intervals are 95% over seeds and
hold that coverage at 3-10 seeds (harness.stats: Student-t, Welch, trimmed-t); every table names its
method and n, so the same store always gives the same report.
The statistics, tables, runs, claims and figures it puts together live in harness.stats,
harness.tables, harness.results, harness.claims and harness.figures.
"""

from __future__ import annotations

import csv
from collections import Counter
from pathlib import Path
from typing import Any

from harness.atomic import atomic_write_text
from harness.claims import (
    CLAIM_COLUMNS,
    VERDICTS,
    Claim,
    Verdict,
    claim_rows,
    evaluation_episodes,
    experiment_claims,
    judge,
    profile_claims,
    readings,
    tally,
)
from harness.envs import FAMILIES
from harness.figures import LAYOUTS, write_figures
from harness.results import ExperimentRuns, Run, complete_values, experiment_runs, metric_bounds
from harness.spec import Experiment
from harness.stats import ALPHA, BOOTSTRAP_MIN_N, LOW_N, bounded_mean_ci, difference_ci, improvement, iqm_ci, mean_ci, seeds_split
from harness.store import NOT_TABULATED, Store
from harness.tables import to_csv, to_markdown

PER_RUN_FIRST = ("run_id", "algorithm", "env", "reward", "seed", "budget_unit", "budget", "status")
PER_RUN_LAST = ("wall_s", "error")
AGGREGATE_COLUMNS = (
    "algorithm", "env", "reward", "budget_unit", "budget", "metric", "n_seeds", "mean", "ci_low", "ci_high", "method",
    "iqm", "iqm_low", "iqm_high", "iqm_method", "robust_low", "robust_high", "robust_method", "episodes", "split", "values",
    "n_failed", "n_missing", "not_complete",
)  # fmt: skip
PAIR_COLUMNS = (
    "env", "metric", "a", "b", "n_a", "n_b", "difference", "diff_low", "diff_high", "diff_method", "p_value", "p_min",
    "poi", "poi_low", "poi_high",
)  # fmt: skip


def per_run_rows(er: ExperimentRuns) -> tuple[list[dict[str, Any]], list[str]]:
    """One row per expected run: spec, status, every scalar summary figure, or why it is not complete."""
    rows = []
    for r in er.runs:
        unit, budget = r.budget
        row: dict[str, Any] = {"run_id": r.run_id, "algorithm": r.cell[0], "env": r.cell[1], "reward": r.cell[2], "seed": r.spec["seed"]}
        row |= {"budget_unit": unit, "budget": budget, "status": r.status, "error": r.error}
        row |= {k: v for k, v in r.summary.items() if k not in row and k not in NOT_TABULATED and not isinstance(v, (dict, list))}
        rows.append(row)
    keys = {k for row in rows for k in row}
    headline = [m for family in FAMILIES.values() for m in family.headline if m in keys]
    columns = list(PER_RUN_FIRST) + list(dict.fromkeys(headline))
    columns += sorted(keys - set(columns) - set(PER_RUN_LAST)) + list(PER_RUN_LAST)
    return rows, columns


def _cell_runs(er: ExperimentRuns, cell: tuple[str, str, str]) -> list[Run]:
    return [r for r in er.runs if r.cell == cell]


def aggregate_rows(er: ExperimentRuns) -> list[dict[str, Any]]:
    """One row per cell and headline figure: mean, interval, IQM over complete seeds; the rest listed."""
    rows = []
    for cell in er.cells:
        runs = _cell_runs(er, cell)
        unit, budget = runs[0].budget
        family = FAMILIES.get(cell[1])
        metrics = family.headline if family else sorted({k for r in runs for k, v in r.summary.items() if isinstance(v, (int, float))})
        not_complete = "; ".join(
            f"s{r.spec['seed']} {r.status}" + (f" ({r.error})" if r.error else "") for r in runs if r.status != "complete"
        )
        for metric in metrics:
            vals = complete_values(runs, metric)
            if not vals and metric not in {k for r in runs for k in r.summary}:
                continue
            bounds = metric_bounds(metric)
            trials = _trials(runs, metric)
            est, robust = mean_ci(vals, bounds, trials), iqm_ci(vals, bounds, trials)
            free = bounded_mean_ci(vals, bounds)
            rows.append(
                {
                    "algorithm": cell[0], "env": cell[1], "reward": cell[2], "budget_unit": unit, "budget": budget, "metric": metric,
                    "n_seeds": est.n, "mean": est.mean, "ci_low": est.low, "ci_high": est.high, "method": est.method,
                    "iqm": robust.mean, "iqm_low": robust.low, "iqm_high": robust.high, "iqm_method": robust.method,
                    "robust_low": free.low, "robust_high": free.high, "robust_method": free.method if bounds else "",
                    "episodes": sum(trials) if trials else None, "split": "seeds split" if seeds_split(vals, trials, bounds) else "",
                    "values": tuple(vals),
                    "n_failed": sum(r.status in ("failed", "damaged") for r in runs),
                    "n_missing": sum(r.status in ("missing", "unfinished") for r in runs), "not_complete": not_complete,
                }
            )  # fmt: skip
    return rows


def _trials(runs: list[Run], metric: str) -> list[int] | None:
    """The evaluation episodes behind each complete run's rate `metric`, in complete_values' order;
    None where any is unknown (not a rate of episodes)."""
    trials = [evaluation_episodes(r, metric) for r in runs if r.status == "complete" and isinstance(r.summary.get(metric), (int, float))]
    return None if not trials or any(t is None for t in trials) else [int(t) for t in trials if t is not None]


def pair_rows(er: ExperimentRuns) -> list[dict[str, Any]]:
    """Every pair of cells on one env, on its family's first metric: the difference of means (Welch,
    with the exact permutation p of a above b) and the probability that a run of a beats one of b."""
    rows = []
    for i, ca in enumerate(er.cells):
        for cb in er.cells[i + 1 :]:
            family = FAMILIES.get(ca[1])
            if cb[1] != ca[1] or family is None:
                continue
            metric = family.metric_names[0]
            a, b = complete_values(_cell_runs(er, ca), metric), complete_values(_cell_runs(er, cb), metric)
            if len(a) < 2 or len(b) < 2:
                continue
            ta, tb = _trials(_cell_runs(er, ca), metric), _trials(_cell_runs(er, cb), metric)
            d, poi = difference_ci(a, b, bounds=metric_bounds(metric), trials_a=ta, trials_b=tb), improvement(a, b)
            rows.append(
                {
                    "env": ca[1], "metric": metric, "a": f"{ca[0]} ({ca[2]})", "b": f"{cb[0]} ({cb[2]})", "n_a": len(a), "n_b": len(b),
                    "difference": d.mean, "diff_low": d.low, "diff_high": d.high, "diff_method": d.method, "p_value": d.p,
                    "p_min": d.p_min, "poi": poi.mean, "poi_low": poi.low, "poi_high": poi.high,
                }
            )  # fmt: skip
    return rows


def against_baseline(er: ExperimentRuns, baseline: str | None) -> str:
    """For an experiment of grid variants drawn against a baseline variant: each variant's difference
    of means from it on the curve's measure (Welch 95% interval, one-sided permutation p of the
    variant above the baseline), largest first; '' for other experiments or without two seeds a side."""
    cells = {c[0]: c for c in er.cells}
    if baseline not in cells or not any(":" in label for label in cells):
        return ""
    family = FAMILIES.get(cells[baseline][1])
    metric = family.metric_names[0] if family else "success_rate"
    base = complete_values(_cell_runs(er, cells[baseline]), metric)
    base_trials = _trials(_cell_runs(er, cells[baseline]), metric)
    if len(base) < 2:
        return ""
    effects = []
    for label, cell in cells.items():
        vals = complete_values(_cell_runs(er, cell), metric)
        if label != baseline and len(vals) >= 2:
            d = difference_ci(
                vals, base, bounds=metric_bounds(metric), trials_a=_trials(_cell_runs(er, cell), metric), trials_b=base_trials
            )
            effects.append((d.mean, f"`{label}` {d.mean:+.2f} [{d.low:.2f}, {d.high:.2f}] (p = {d.p:.2g}, n = {len(vals)})"))
    if not effects:
        return ""
    listed = "; ".join(text for _, text in sorted(effects, key=lambda e: -e[0]))
    return (
        f"Against the baseline `{baseline}` (final `{metric}`, difference of means over seeds, Welch 95% interval no narrower "
        f"than the pooled episodes allow): {listed}.\n"
    )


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
    """The experiment's REPORT.md section: provenance, claims, results over seeds, runs not complete, figures."""
    exp = er.experiment
    agg_cols = [c for c in AGGREGATE_COLUMNS if c not in ("env", "budget_unit")]
    name = exp.report_name(er.profile)
    parts = [f"## {name}\n", f"{exp.description}\n", "### Provenance\n", "\n".join(provenance_lines(er)) + "\n"]
    if verdicts:
        parts += ["### Claims of the thesis\n", tally(verdicts) + ".\n"]
        by_figure: dict[str, list[Verdict]] = {}
        for v in verdicts:
            by_figure.setdefault(v.claim.figure, []).append(v)
        if len(by_figure) > 1:
            parts.append("\n".join(f"- {figure}: {tally(vs)}" for figure, vs in by_figure.items()) + "\n")
        by_source: dict[str, list[str]] = {}  # claims that share a source named once, in the claims' order
        for v in verdicts:
            if v.claim.source:
                by_source.setdefault(v.claim.source, []).append(v.claim.id)
        if by_source:
            sources = "; ".join(f"{', '.join(ids)}: {source}" for source, ids in by_source.items())
            parts.append(f"Not from the thesis text: {sources}.\n")
        rows = [r | {"verdict": r["verdict"] + (f" ({r['caveat']})" if r["caveat"] else "")} for r in claim_rows(verdicts)]
        shown = (
            "claim", "figure", "metric", "budget", "thesis", "ours", "ci_low", "ci_high", "method", "n_seeds", "values",
            "p_value", "p_against", "p_min", "poi", "verdict", "size", "seeds_needed", "why", "also", "also_ours", "also_low",
            "also_high", "also_verdict",
        )  # fmt: skip
        parts.append(to_markdown(rows, [c for c in shown if any(r.get(c) not in (None, "") for r in rows)]))
        if read := readings(verdicts):  # claims restated with another reading of a cell (fig12: e2e as bc-e2e or ddpg-her)
            parts.append(read + "\n")
        measures: dict[str, list[str]] = {}
        for v in verdicts:
            measures.setdefault(f"{v.claim.plotted} (`{v.claim.metric}`)", []).append(v.claim.id)
        parts.append("What the thesis plotted, and the measure each claim is judged on:\n")
        parts.append("\n".join(f"- {', '.join(ids)}: {text}" for text, ids in measures.items()) + "\n")
        parts.append(
            f"ours: mean over seeds (or difference of means), 95% interval by `method` (t: Student-t; welch: Welch; +cp: widened "
            f"to hold the exact interval of the pooled evaluation episodes, Clopper-Pearson or Newcombe's from it), n seeds (the "
            f"smaller cell's, for a difference), values: each seed's (a | b for a difference); p_value: exact one-sided "
            f"permutation p in the claim's direction, p_against: in the other, p_min: the smallest either can be (1/C(n+m, n): "
            f"0.05 at 3 against 3 seeds, 0.004 at 5 against 5); every decision one-sided at {ALPHA:g} (each side of the 95% "
            f"interval, and the p); poi: probability of improvement, U/(n m); size: ours minus the claim's line; seeds_needed: "
            f"seeds (per side) for 80% power at {ALPHA:g} if the truth were what we observe; low n: fewer than {LOW_N} seeds; "
            f"seeds split: a cell's seeds fall into two groups beyond evaluation noise (their values listed), where no interval "
            f"from few seeds holds its 95% (docs/statistics.md). `also`: the claim's second measure, judged by the same rule, "
            f"beside.\n"
        )
        parts.append(
            "Verdicts, one rule each (docs/statistics.md): reproduced: the interval lies on the claim's side of its line "
            f"(for a comparison the exact p <= {ALPHA:g} too); contradicted (ours below / ours above): it lies wholly on the "
            "other side (the exact test agreeing), by `size`; equivalent: a difference inside the claim's stated "
            "+-`equivalence`; underpowered: none of these (the interval straddles the line, or the exact test cannot reach "
            f"{ALPHA:g} at these seeds, p_min), `seeds_needed` says how many would decide it; inconclusive at this budget: the "
            "runs are shorter than the claim's budget and it is not reproduced early; not run: a cell has no complete runs.\n"
        )
    parts += ["### Results over seeds\n", to_markdown(aggregate, agg_cols)]
    parts.append(
        "mean's interval by `method` (+cp: no narrower than the Clopper-Pearson interval of the pooled evaluation episodes, "
        "`episodes` of them; returns and progress have no such floor: their per-episode spread is not stored); robust: a "
        "distribution-free interval (dkw) that holds for any spread of seeds, split ones included; split: the seeds fall into "
        "two groups beyond evaluation noise.\n"
    )
    if effects := against_baseline(er, LAYOUTS[exp.judged_as].baseline if exp.judged_as in LAYOUTS else None):
        parts.append(effects)
    bad = [r for r in er.runs if r.status != "complete"]
    parts.append("### Runs not complete\n")
    parts.append(
        to_markdown([{"run_id": r.run_id, "status": r.status, "error": r.error} for r in bad], ["run_id", "status", "error"])
        if bad
        else "None.\n"
    )
    parts += ["### Figures\n"] + [f"![{p.stem}]({p.relative_to(root).as_posix()})\n" for p in figures]
    parts.append(
        f"Tables: `tables/{name}/per_run.csv`, `aggregate.csv` (IQM with its trimmed-t interval), `claims.csv`, "
        f"`pairs.csv` (every pair of cells: Welch difference, permutation p, probability of improvement, its bootstrap "
        f"interval only from {BOOTSTRAP_MIN_N} runs a side) (and `.md`).\n"
    )
    return "\n".join(parts)


def report_experiment(root: Path, exp: Experiment, profile: str | None = None, claims: list[Claim] | None = None) -> list[Verdict]:
    """Write the experiment's tables, figure and REPORT.md section; returns the claims' verdicts."""
    claims = experiment_claims(exp, claims)  # validated before anything is written
    store = Store(root)
    er = experiment_runs(root, exp, profile)
    name = exp.report_name(er.profile)
    tables = store.table_dir(name)
    rows, columns = per_run_rows(er)
    atomic_write_text(tables / "per_run.csv", to_csv(rows, columns))
    atomic_write_text(tables / "per_run.md", to_markdown(rows, columns))
    aggregate = aggregate_rows(er)
    atomic_write_text(tables / "aggregate.csv", to_csv(aggregate, AGGREGATE_COLUMNS))
    atomic_write_text(tables / "aggregate.md", to_markdown(aggregate, AGGREGATE_COLUMNS))
    pairs = pair_rows(er)
    atomic_write_text(tables / "pairs.csv", to_csv(pairs, PAIR_COLUMNS))
    atomic_write_text(tables / "pairs.md", to_markdown(pairs, PAIR_COLUMNS))
    verdicts = [judge(c, er) for c in profile_claims(exp, er.profile, claims)]
    atomic_write_text(tables / "claims.csv", to_csv(claim_rows(verdicts), CLAIM_COLUMNS))
    atomic_write_text(tables / "claims.md", to_markdown(claim_rows(verdicts), CLAIM_COLUMNS))
    # the thesis's plotted measure of a cell, where a claim judges it on one beside a second (`also`)
    measures = {(v.claim.algorithm, v.claim.reward): v.claim.metric for v in verdicts if v.claim.also}
    figures = write_figures(er, root / "figures" / name, measures)
    atomic_write_text(tables / "report.md", section(er, aggregate, verdicts, figures, root))
    write_report_md(root)
    return verdicts


def verdict_summary(root: Path) -> str:
    """REPORT.md's verdict summary: per experiment (report) and figure, how many claims got each
    verdict, from every DIR/tables/*/claims.csv; '' when none has a claim."""
    rows = []
    for path in sorted((root / "tables").glob("*/claims.csv")):
        with path.open(newline="", encoding="utf-8") as f:
            claims = list(csv.DictReader(f))
        by_figure: dict[str, Counter[str]] = {}
        for c in claims:
            by_figure.setdefault(c["figure"], Counter())[c["verdict"]] += 1
        for figure, counts in by_figure.items():
            rows.append({"report": path.parent.name, "figure": figure} | {v: counts[v] for v in VERDICTS})
    if not rows:
        return ""
    return (
        "## Verdicts\n\nClaims per report and figure by verdict (the rules: docs/statistics.md).\n\n"
        + to_markdown(rows, ["report", "figure", *VERDICTS])
        + "\n"
    )


def write_report_md(root: Path) -> Path:
    """DIR/REPORT.md: every experiment's section found under DIR/tables, in name order."""
    sections = sorted((root / "tables").glob("*/report.md"))
    head = (
        "# rrlbench report\n\nBuilt by `rrlbench report` from the runs in this results folder only. Intervals: 95% over "
        "seeds, made to hold that coverage at few seeds: Student-t for a mean, Welch for a difference of means (with an exact "
        "permutation p-value), each no narrower than the exact interval of the pooled evaluation episodes where the measure "
        "is a rate of episodes; trimmed-t (Tukey-McLaughlin) for the IQM (interquartile mean); a distribution-free interval "
        f"beside (it holds where seeds split); a percentile bootstrap only from {BOOTSTRAP_MIN_N} runs a side. Every decision "
        f"is one-sided at {ALPHA:g}. Claims and their rules: `baselines/thesis.toml`, docs/statistics.md.\n"
    )
    text = head + "\n" + verdict_summary(root) + "\n".join(s.read_text(encoding="utf-8") for s in sections)
    atomic_write_text(root / "REPORT.md", text)
    return root / "REPORT.md"
