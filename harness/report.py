"""Builds an experiment's report from the results store only: its tables, figure and REPORT.md section.

Numbers carry where they came from: every table row names its runs, REPORT.md the profile, seeds,
package versions and git commits found in the runs' spec.json. Intervals are 95% percentile
bootstraps over seeds with a fixed generator seed, so the same store always gives the same report.
The statistics, tables, runs, claims and figures it puts together live in harness.stats,
harness.tables, harness.results, harness.claims and harness.figures.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path
from typing import Any

from harness.atomic import atomic_write_text
from harness.claims import CLAIM_COLUMNS, Claim, Verdict, claim_rows, judge, load_claims
from harness.envs import FAMILIES
from harness.figures import write_figures
from harness.results import ExperimentRuns, Run, complete_values, experiment_runs
from harness.spec import Experiment
from harness.stats import BOOTSTRAP_SEED, RESAMPLES, iqm, mean_ci
from harness.store import CHECKSUMS, Store
from harness.tables import format_cell, to_csv, to_markdown

PER_RUN_FIRST = ("run_id", "algorithm", "env", "reward", "seed", "budget_unit", "budget", "status")
PER_RUN_LAST = ("wall_s", "error")
AGGREGATE_COLUMNS = (
    "algorithm", "env", "reward", "budget_unit", "budget", "metric", "n_seeds", "mean", "ci_low", "ci_high", "iqm",
    "values", "n_failed", "n_missing", "not_complete",
)  # fmt: skip


def per_run_rows(er: ExperimentRuns) -> tuple[list[dict[str, Any]], list[str]]:
    """One row per expected run: spec, status, every scalar summary figure, or why it is not complete."""
    rows = []
    for r in er.runs:
        unit, budget = r.budget
        row: dict[str, Any] = {"run_id": r.run_id, "algorithm": r.cell[0], "env": r.cell[1], "reward": r.cell[2], "seed": r.spec["seed"]}
        row |= {"budget_unit": unit, "budget": budget, "status": r.status, "error": r.error}
        row |= {k: v for k, v in r.summary.items() if k not in row and k not in CHECKSUMS and not isinstance(v, (dict, list))}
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
            est = mean_ci(vals)
            rows.append(
                {
                    "algorithm": cell[0], "env": cell[1], "reward": cell[2], "budget_unit": unit, "budget": budget, "metric": metric,
                    "n_seeds": est.n, "mean": est.mean, "ci_low": est.low, "ci_high": est.high, "iqm": iqm(vals) if vals else math.nan,
                    "values": " ".join(format_cell(v) for v in vals),
                    "n_failed": sum(r.status in ("failed", "damaged") for r in runs),
                    "n_missing": sum(r.status in ("missing", "unfinished") for r in runs), "not_complete": not_complete,
                }
            )  # fmt: skip
    return rows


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
