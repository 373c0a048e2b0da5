"""Compare two results stores run by run: has a change moved a result?

Runs are matched by (algorithm, env, reward, seed, budget), not by run id, so that a changed
default (a learning rate in a plugin) still meets its old run and shows up as a difference.
Single-process algorithms must match exactly (wall-clock columns aside); the experiment file's
`[tolerances]` names the approximate ones and how far their figures may move. A run whose files
disagree (harness/store.py) is `damaged`, one failed or unfinished `not comparable`: never judged,
and, like a run on one side only, a failure under `--strict` (and in `regress`), the reason in its note.
"""

from __future__ import annotations

import dataclasses
import math
from collections import defaultdict
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeGuard

import pandas as pd

from harness.atomic import atomic_write_text
from harness.envs import FAMILIES
from harness.errors import InputError
from harness.results import Run, metric_bounds, stored_runs
from harness.spec import Experiment, Tolerances, builtin_experiments, load_experiment
from harness.stats import difference_ci, mean_ci
from harness.store import CHECKSUMS, CLOCKS, METRICS, SUMMARY, spec_problem
from harness.tables import format_cell, to_csv, to_markdown

COLUMNS = (
    "algorithm", "env", "reward", "seed", "budget_unit", "budget", "metric", "baseline", "candidate", "difference",
    "tolerance", "baseline_ci_low", "baseline_ci_high", "outside_interval", "same_spec", "bit_identical", "verdict", "note",
)  # fmt: skip
MOVED = ("moved", "changed")
ONE_SIDED = ("only in baseline", "only in candidate")
NOT_JUDGED = ("damaged", "not comparable")  # a side's run is damaged (its files disagree), or failed / unfinished

Key = tuple[str, str, str, int, str, Any]


def key(run: Run) -> Key:
    unit, budget = run.budget
    return (*run.cell, run.spec["seed"], unit, budget)


@dataclass(frozen=True)
class Comparison:
    rows: list[dict[str, Any]]
    pairs: int

    def moved(self, strict: bool = False) -> bool:
        """Whether a result moved; strictly, also a run on one side only, damaged or not finished."""
        bad = MOVED + (ONE_SIDED + NOT_JUDGED if strict else ())
        return any(r["verdict"] in bad for r in self.rows)

    def tally(self) -> dict[str, int]:
        out: dict[str, int] = defaultdict(int)
        for r in self.rows:
            out[r["verdict"]] += 1
        return dict(out)


def _tolerances_for(cells: set[tuple[str, str, str]], experiment: Experiment | None) -> dict[tuple[str, str, str], Tolerances]:
    """Each cell's tolerances: the given experiment's, else a built-in experiment's holding the cell, else exact."""
    if experiment is not None:
        return {c: experiment.tolerances for c in cells}
    found: dict[tuple[str, str, str], Tolerances] = {}
    for name in builtin_experiments():
        exp = load_experiment(name)
        for c in exp.cells():
            found.setdefault(c, exp.tolerances)
    return {c: found.get(c, Tolerances()) for c in cells}


def _metrics_table(run: Run, ignore: tuple[str, ...]) -> pd.DataFrame:
    assert run.folder is not None, f"{run.run_id} is not stored"  # only stored, complete runs are compared
    frame = pd.read_csv(run.folder / "metrics.csv", dtype=str, keep_default_na=False)  # text: exact comparison
    return frame.drop(columns=[c for c in ignore if c in frame.columns])


def _figures(run: Run, ignore: tuple[str, ...]) -> dict[str, Any]:
    return {k: v for k, v in run.summary.items() if k not in ignore and k not in (*CHECKSUMS, *CLOCKS) and k != "run_id"}


def _numeric(value: Any) -> TypeGuard[int | float]:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _versions(run: Run) -> tuple[Any, Any]:
    return run.provenance.get("packages"), run.provenance.get("python")


def _cpu(run: Run) -> Any:
    return run.provenance.get("cpu")


def _pair_rows(base: Run, cand: Run, tol: Tolerances, base_cell: list[Run]) -> list[dict[str, Any]]:
    """One row per headline figure of a matched pair (and, for exact algorithms, one for metrics.csv)."""
    exact = base.cell[0] not in tol.approximate
    other_cpu = exact and _cpu(base) != _cpu(cand)
    if other_cpu:  # bit-identity cannot be expected: judge with the metric's tolerance, else other_cpu
        exact = False
        tol = dataclasses.replace(tol, default=tol.other_cpu)
    same_spec = base.run_id == cand.run_id
    bf, cf = _figures(base, tol.ignore), _figures(cand, tol.ignore)
    identical = bf == cf and _metrics_table(base, tol.ignore).equals(_metrics_table(cand, tol.ignore))
    expect_identical = exact and same_spec and _versions(base) == _versions(cand)
    note = ""
    if not same_spec:
        diffs = sorted(k for k in set(base.spec) | set(cand.spec) if base.spec.get(k) != cand.spec.get(k))
        conf = base.spec.get("config") or {}, cand.spec.get("config") or {}
        diffs = [d for d in diffs if d != "config"] + [
            f"config.{k}" for k in sorted(set(conf[0]) | set(conf[1])) if conf[0].get(k) != conf[1].get(k)
        ]
        note = "spec differs: " + ", ".join(f"{d}" for d in diffs)
    elif _versions(base) != _versions(cand):
        note = "package versions differ"
    elif other_cpu:
        cpus = (_cpu(base) or "not recorded", _cpu(cand) or "not recorded")
        note = f"made on another CPU ({cpus[0]} against {cpus[1]}): compared within tolerances.other_cpu"
    common = {
        "candidate_run": cand.run_id, "other_cpu": other_cpu,
        "algorithm": base.cell[0], "env": base.cell[1], "reward": base.cell[2], "seed": base.spec["seed"],
        "budget_unit": base.budget[0], "budget": base.budget[1], "same_spec": "yes" if same_spec else "no",
        "bit_identical": ("yes" if identical else "no") if expect_identical else "", "note": note,
    }  # fmt: skip
    family = FAMILIES.get(base.cell[1])
    metrics = [m for m in (family.headline if family else ()) if m in bf or m in cf] or sorted(
        k for k in set(bf) | set(cf) if _numeric(bf.get(k, cf.get(k)))
    )
    rows = []
    for m in metrics:
        b, c = bf.get(m), cf.get(m)
        row = {**common, "metric": m, "baseline": b, "candidate": c}
        if not (_numeric(b) and _numeric(c)):
            row["verdict"] = "same" if b == c else ("changed" if exact else "moved")
            rows.append(row)
            continue
        diff = float(c) - float(b)
        est = mean_ci([float(r.summary[m]) for r in base_cell if _numeric(r.summary.get(m))], metric_bounds(m))
        outside = "" if math.isnan(est.low) else ("yes" if not est.low <= float(c) <= est.high else "no")
        limit = 0.0 if exact else tol.tolerance(m)
        if diff == 0:
            verdict = "same"
        elif exact:
            verdict = "changed"
        else:
            verdict = "moved" if abs(diff) > limit else "within tolerance"
        rows.append(
            row
            | {
                "difference": diff,
                "tolerance": limit,
                "baseline_ci_low": est.low,
                "baseline_ci_high": est.high,
                "outside_interval": outside,
                "verdict": verdict,
            }
        )
    if exact:
        rows.append({**common, "metric": "all figures and metrics.csv", "verdict": "same" if identical else "changed"})
    return rows


def _status(run: Run) -> str:
    return f"{run.status}: {run.error}" if run.error else run.status


def _one_sided(run: Run, side: str, other: Path | None = None) -> dict[str, Any]:
    """A run of one side that the other side lacks; where the other side has its folder, but one
    that is damaged (no spec.json to match it by), the verdict is `damaged`, saying why."""
    row = {
        "algorithm": run.cell[0], "env": run.cell[1], "reward": run.cell[2], "seed": run.spec["seed"], "budget_unit": run.budget[0],
        "budget": run.budget[1], "verdict": f"only in {side}", "note": f"{run.run_id} ({_status(run)})",
    }  # fmt: skip
    folder = other / "runs" / run.run_id if other is not None else None
    kept = folder is not None and any((folder / name).exists() for name in (SUMMARY, METRICS))
    if folder is not None and kept and (problem := spec_problem(folder)):
        there = "candidate" if side == "baseline" else "baseline"
        row |= {"verdict": "damaged", "note": f"{run.run_id}: the {there}'s folder of this run is damaged ({problem})"}
    return row


def _not_judged(b: Run, c: Run) -> dict[str, Any]:
    """A matched pair that cannot be compared: a side damaged, failed or unfinished, and why."""
    verdict = "damaged" if "damaged" in (b.status, c.status) else "not comparable"
    note = "; ".join(f"{side} {_status(r)}" for side, r in (("baseline", b), ("candidate", c)) if r.status != "complete")
    return {**_one_sided(b, "baseline"), "verdict": verdict, "note": f"{c.run_id}: {note}"}


def _in_experiment(experiment: Experiment, run: Run) -> bool:
    """Whether a stored run is one of the experiment's: one of its cells, at a budget one of its
    profiles gives that cell (any budget where a profile leaves it to the algorithm). Another
    experiment's runs of the same cell at another budget (fig12's bc-e2e in cortex's grid) are not."""
    budgets = {s.budget for p in experiment.profiles for s in experiment.runs(p, seeds=1) if (s.algorithm, s.env, s.reward) == run.cell}
    return run.budget in budgets or any(amount is None for _, amount in budgets)


def compare(baseline: Path, candidate: Path, experiment: Experiment | None = None) -> Comparison:
    """Every run of either store (the experiment's runs only, if given), matched and judged."""
    sides = {}
    for name, root in (("baseline", baseline), ("candidate", candidate)):
        if not (root / "runs").is_dir():
            raise InputError(f"{name} {root} is not a results folder (it has no runs/ folder)")
        runs = stored_runs(root)
        if experiment is not None:
            runs = [r for r in runs if _in_experiment(experiment, r)]
        sides[name] = runs
    index: dict[str, defaultdict[Key, list[Run]]] = {name: defaultdict(list) for name in sides}
    for name, runs in sides.items():
        for r in runs:
            index[name][key(r)].append(r)
    tolerances = _tolerances_for({r.cell for runs in sides.values() for r in runs}, experiment)
    rows, pairs = [], 0
    for k in sorted(set(index["baseline"]) | set(index["candidate"]), key=str):
        b_runs, c_runs = list(index["baseline"].get(k, [])), list(index["candidate"].get(k, []))
        # Same key, several specs (e.g. one config changed on purpose): pair equal run ids first.
        matched = [(b, c) for b in b_runs for c in c_runs if b.run_id == c.run_id]
        for b, c in matched:
            b_runs.remove(b)
            c_runs.remove(c)
        while len(b_runs) == 1 and len(c_runs) == 1:
            matched.append((b_runs.pop(), c_runs.pop()))
        for b, c in matched:
            if b.status != "complete" or c.status != "complete":
                rows.append(_not_judged(b, c))
                continue
            pairs += 1
            cell = [r for r in sides["baseline"] if r.cell == b.cell and r.budget == b.budget and r.status == "complete"]
            rows += _pair_rows(b, c, tolerances[b.cell], cell)
        rows += [_one_sided(r, "baseline", candidate) for r in b_runs] + [_one_sided(r, "candidate", baseline) for r in c_runs]
    if not pairs:
        scope = f" of experiment {experiment.name}" if experiment else ""
        counts = f"baseline {len(sides['baseline'])}, candidate {len(sides['candidate'])} runs{scope}"
        raise InputError(f"the two stores have no complete runs in common (same algorithm, env, reward, seed and budget; {counts})")
    return Comparison(rows, pairs)


def terminal_table(rows: list[dict[str, Any]]) -> str:
    """An aligned plain-text table of the rows that matter on a terminal."""
    cols = (
        "algorithm",
        "reward",
        "seed",
        "budget",
        "metric",
        "baseline",
        "candidate",
        "difference",
        "outside_interval",
        "bit_identical",
        "verdict",
        "note",
    )
    heads = {"outside_interval": "outside_ci", "bit_identical": "bit_id"}
    cells = [[heads.get(c, c) for c in cols]] + [[format_cell(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(cols))]
    return "\n".join("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)).rstrip() for row in cells)


def write_tables(result: Comparison, folder: Path, name: str) -> list[Path]:
    paths = [folder / f"{name}.csv", folder / f"{name}.md"]
    atomic_write_text(paths[0], to_csv(result.rows, COLUMNS))
    atomic_write_text(paths[1], to_markdown(result.rows, COLUMNS))
    return paths


@dataclass(frozen=True)
class Check:
    """A sweep's runs against a reference store's (the committed one): lines to print, and whether they agree."""

    lines: list[str]
    agree: bool


def check_runs(baseline: Path, candidate: Path, experiment: Experiment, run_ids: Collection[str]) -> Check:
    """The candidate store's runs `run_ids` (one sweep's) against the baseline store's runs of the same specs.

    Per cell: how many runs are bit-identical (same spec, package versions and CPU kind: an exact
    algorithm must be), and how many are within the experiment's tolerances (runs made on another
    CPU, or approximate algorithms). Where a cell is not bit-identical throughout, its mean here is
    also set against the baseline's by Welch's 95% interval of the difference, the test that fits a
    learner whose single runs diverge on another CPU. They agree when every exact same-CPU run is
    bit-identical and no cell's difference of means excludes 0.
    """
    result = compare(baseline, candidate, experiment)
    rows = [r for r in result.rows if r.get("candidate_run") in run_ids]
    if not rows:
        raise InputError(f"{baseline} holds none of this sweep's runs to compare with")
    base_runs = [r for r in stored_runs(baseline) if r.status == "complete" and _in_experiment(experiment, r)]
    cand_runs = {r.run_id: r for r in stored_runs(candidate) if r.run_id in run_ids}
    cpus = {(_cpu(b), _cpu(c)) for b in base_runs for c in cand_runs.values() if b.cell == c.cell}
    lines, agree = [], True
    cells = dict.fromkeys((r["algorithm"], r["env"], r["reward"]) for r in rows)
    for cell in cells:
        mine = [r for r in rows if (r["algorithm"], r["env"], r["reward"]) == cell]
        runs = {r["candidate_run"] for r in mine}
        whole = {r["candidate_run"]: r for r in mine if r["metric"] == "all figures and metrics.csv"}
        identical = sum(r["verdict"] == "same" for r in whole.values())
        metric = FAMILIES[cell[1]].headline[0] if cell[1] in FAMILIES else mine[0]["metric"]
        judged = [r for r in mine if r["metric"] == metric]
        tally: dict[str, int] = defaultdict(int)
        for r in judged:
            tally[r["verdict"]] += 1
        name = "/".join(cell)
        if whole and identical == len(runs):
            lines.append(f"  {name}: {len(runs)} runs, all bit-identical")
            continue
        exact_same_cpu = [r for r in whole.values() if not r["other_cpu"] and r["bit_identical"] == "yes"]
        changed = [r for r in whole.values() if r["bit_identical"] == "no" and not r["other_cpu"]]
        agree = agree and not changed
        said = ", ".join(f"{n} {v}" for v, n in sorted(tally.items()))
        line = f"  {name}: {len(runs)} runs, {metric}: {said}" + (f" ({len(exact_same_cpu)} bit-identical)" if exact_same_cpu else "")
        here = [float(cand_runs[rid].summary[metric]) for rid in runs if rid in cand_runs and _numeric(cand_runs[rid].summary.get(metric))]
        there = [float(b.summary[metric]) for b in base_runs if b.cell == cell and _numeric(b.summary.get(metric))]
        if len(here) >= 2 and len(there) >= 2:
            est = difference_ci(here, there, bounds=metric_bounds(metric))
            inside = est.low <= 0 <= est.high
            agree = agree and inside
            line += (
                f"; mean here {sum(here) / len(here):.4g} (n={len(here)}), there {sum(there) / len(there):.4g} (n={len(there)}),"
                f" difference [{est.low:.4g}, {est.high:.4g}] {'holds' if inside else 'EXCLUDES'} 0"
            )
        lines.append(line)
    kinds = {"same CPU kind" if a == b else "another CPU kind" for a, b in cpus}
    where = ", ".join(sorted(kinds)) or "no CPU recorded"
    cpu_names = sorted({c for pair in cpus for c in pair if c})
    head = f"against {baseline} ({where}: {'; '.join(cpu_names)}):"
    tail = (
        "agrees: bit-identical on the same CPU kind, within tolerances and intervals elsewhere"
        if agree
        else "DIFFERS: see the lines above (`rrlbench compare` gives the table)"
    )
    return Check([head, *lines, tail], agree)
