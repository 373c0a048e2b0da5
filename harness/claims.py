"""The thesis's claims (baselines/thesis.toml) and their verdicts against an experiment's stored runs.

A claim names a cell, the measure the thesis plotted (its `metric`), a budget and a rule; `judge`
applies the rule to the 95% interval over seeds (Student-t of a mean, Welch of a difference: see
harness.stats) and says which numbers decided it. A claim may name a second measure (`also`) that
the harness has for the same cell: it is judged by the same rule and shown beside, never instead.
A run longer than the claim's budget is judged on its curve at the budget, not on its last value.
"""

from __future__ import annotations

import math
import tomllib
from collections import Counter
from dataclasses import dataclass
from importlib import resources
from typing import Any

from harness.errors import InputError
from harness.results import ExperimentRuns, metric_bounds, value_at_budget
from harness.stats import LOW_N, NAN, Estimate, difference_ci, improvement, mean_ci

THESIS = resources.files("baselines") / "thesis.toml"
CLAIM_COLUMNS = (
    "claim", "section", "figure", "text", "plotted", "metric", "budget", "rule", "thesis", "ours", "ci_low", "ci_high",
    "method", "n_seeds", "p_value", "p_min", "poi", "verdict", "caveat", "why", "also", "also_ours", "also_low",
    "also_high", "also_verdict",
)  # fmt: skip
VERDICTS = ("reproduced", "not reproduced", "inconclusive", "inconclusive at this budget")


@dataclass(frozen=True)
class Claim:
    """One claim of baselines/thesis.toml: `rule` applied to `metric` of (algorithm, reward) after `budget` of `budget_unit`."""

    id: str
    experiment: str
    section: str
    figure: str
    text: str
    algorithm: str
    reward: str
    metric: str  # the measure the thesis plotted, as this harness computes it (a summary.json figure)
    plotted: str  # what the thesis plotted for this claim, in words
    rule: str
    thesis: Any
    budget_unit: str
    budget: int
    tolerance: float = 0.0
    threshold: float = 0.0
    margin: float = 0.0
    than: tuple[str, str] | None = None  # (algorithm, reward) of the cell compared with
    than_metric: str = ""  # the compared cell's measure, when the thesis plotted another for it (default: metric)
    also: str = ""  # a second measure of the claim's cell, judged beside (the default, '', none)
    early: bool = False
    min_seeds: int = 2
    source: str = ""  # where the number comes from when it is not the thesis text (the author's public code)
    # The id of a claim this one restates with another reading of one of its cells: the same rule, the
    # cell (or the `than` cell) read as another algorithm (fig12: the thesis's "e2e" as RL, not as BC).
    restates: str = ""


RULES = ("value", "at_least", "at_most", "greater", "not_greater")
_CLAIM_KEYS = {f.name for f in Claim.__dataclass_fields__.values()} - {"budget_unit", "than_metric"}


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
        if raw.get("also") is not None and raw.get("also") == raw.get("metric"):
            raise InputError(f"{where}: 'also' names its own metric")
        if than is not None and (not isinstance(than, dict) or set(than) - {"algorithm", "reward", "metric"}):
            raise InputError(f"{where}: 'than' takes algorithm, reward and (optionally) metric")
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
                    than_metric=than.get("metric", "") if than else "",
                )
            )
        except (TypeError, KeyError) as exc:
            raise InputError(f"{where} is incomplete ({exc})") from None
    by_id = {c.id: c for c in claims}
    for c in claims:
        if not c.restates:
            continue
        original = by_id.get(c.restates)
        if original is None or original.restates:
            raise InputError(f"claim {c.id} of {source} restates {c.restates!r}, which is not a claim there that restates none")
        one_cell = (c.algorithm != original.algorithm) != ((c.than or ())[:1] != (original.than or ())[:1])
        if c.experiment != original.experiment or c.rule != original.rule or not one_cell:
            raise InputError(
                f"claim {c.id} of {source} must be {c.restates} (experiment, rule) with exactly one cell, its own or `than`, "
                "read as another algorithm"
            )
    return claims


def reading(claim: Claim, original: Claim) -> tuple[str, str]:
    """(the original's algorithm, the restating claim's) for the one cell the two read differently."""
    if claim.algorithm != original.algorithm:
        return original.algorithm, claim.algorithm
    assert claim.than is not None and original.than is not None, "parse_claims checked it"
    return original.than[0], claim.than[0]


def load_claims(path: Any = THESIS) -> list[Claim]:
    """The thesis's claims (baselines/thesis.toml, shipped with the package)."""
    return parse_claims(path.read_text(encoding="utf-8"), "baselines/thesis.toml" if path is THESIS else str(path))


@dataclass(frozen=True)
class Verdict:
    """A claim judged on its metric: our estimate (of the difference, for greater and not_greater),
    one of VERDICTS and why; `also` the same for the claim's second measure (None without one)."""

    claim: Claim
    ours: Estimate
    verdict: str
    why: str
    poi: Estimate = NAN  # probability of improvement over the `than` cell (rules greater, not_greater)
    also: Verdict | None = None

    @property
    def caveat(self) -> str:
        """'low n' where a cell has fewer than LOW_N seeds: the interval holds its coverage, but is wide."""
        return "low n" if 0 < self.ours.n < LOW_N else ""


def _decide(rule: str, est: Estimate, claim: Claim) -> tuple[str, str]:
    """(verdict, why) of the rule against the estimate's interval, before the budget is considered."""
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


def judge(claim: Claim, er: ExperimentRuns, metric: str = "") -> Verdict:
    """Apply the claim's rule to the stored runs, on its metric (or `metric`, for the second
    measure); why says which numbers decided it."""
    metric = metric or claim.metric
    cells = [(claim.algorithm, claim.reward, metric)]
    if claim.than:
        cells.append((*claim.than, claim.than_metric or metric))
    groups, read_off = [], []
    for algorithm, reward, m in cells:
        runs = er.find_cell(algorithm, reward)
        if not runs:
            return Verdict(claim, NAN, "inconclusive", f"the experiment has no {algorithm} ({reward}) runs under profile {er.profile}")
        at_budget = [value_at_budget(r, m, claim.budget_unit, claim.budget) for r in runs]
        vals = [v for v, _ in at_budget if v is not None]
        if any(off for _, off in at_budget):
            length = f"{runs[0].budget[1]}-{claim.budget_unit}"
            read_off.append(f"{algorithm} read at {claim.budget} {claim.budget_unit} on the curves of its {length} runs")
        if len(vals) < claim.min_seeds:
            why = f"{algorithm} ({reward}) has {len(vals)} complete run(s) with {m} of {len(runs)}; needs {claim.min_seeds}"
            return Verdict(claim, mean_ci(vals, metric_bounds(m)), "inconclusive", why)
        groups.append((runs, vals))
    if claim.than:
        bounds = metric_bounds(metric) if metric_bounds(cells[1][2]) == metric_bounds(metric) else None
        est, poi = difference_ci(groups[0][1], groups[1][1], claim.margin, bounds), improvement(groups[0][1], groups[1][1])
    else:
        est, poi = mean_ci(groups[0][1], metric_bounds(metric)), NAN
    verdict, why = _decide(claim.rule, est, claim)
    if read_off:
        why += f"; {'; '.join(read_off)}"
    if claim.than and not math.isnan(est.p):
        why += f"; permutation p = {est.p:.3g}" + (" (the smallest possible at these seeds)" if est.p <= est.p_min + 1e-12 else "")
    also = judge(claim, er, claim.also) if claim.also and metric == claim.metric else None
    unit, _ = groups[0][0][0].budget
    if unit != claim.budget_unit:
        return Verdict(claim, est, "inconclusive", f"runs are budgeted in {unit}, the claim in {claim.budget_unit}; {why}", poi, also)
    # Budgets compare in the claim's unit only: a compared cell counted otherwise (a reference
    # policy's episodes against a learner's steps) does not make the claim short of budget.
    short = []
    for runs, _ in groups:
        ran_unit, ran = runs[0].budget
        line = f"{runs[0].cell[0]} ran {ran} {ran_unit}"
        if ran_unit == claim.budget_unit and ran is not None and ran < claim.budget and line not in short:
            short.append(line)
    if short and not (claim.early and verdict == "reproduced"):
        why = f"{'; '.join(short)}, the claim is about {claim.budget} {claim.budget_unit}; {why}"
        return Verdict(claim, est, "inconclusive at this budget", why, poi, also)
    return Verdict(claim, est, verdict, why, poi, also)


def claim_rows(verdicts: list[Verdict]) -> list[dict[str, Any]]:
    """One row per verdict, with CLAIM_COLUMNS."""
    rows = []
    for v in verdicts:
        c, also = v.claim, v.also
        rows.append(
            {
                "claim": c.id, "section": c.section, "figure": c.figure, "text": c.text, "plotted": c.plotted, "metric": c.metric,
                "budget": f"{c.budget} {c.budget_unit}", "rule": c.rule, "thesis": c.thesis, "ours": v.ours.mean,
                "ci_low": v.ours.low, "ci_high": v.ours.high, "method": v.ours.method, "n_seeds": v.ours.n, "p_value": v.ours.p,
                "p_min": v.ours.p_min, "poi": v.poi.mean, "verdict": v.verdict, "caveat": v.caveat, "why": v.why,
                "also": c.also, "also_ours": also.ours.mean if also else None, "also_low": also.ours.low if also else None,
                "also_high": also.ours.high if also else None, "also_verdict": also.verdict if also else None,
            }
        )  # fmt: skip
    return rows


def readings(verdicts: list[Verdict]) -> str:
    """A sentence on the claims judged under two readings of one cell (`restates`): each reading's
    verdicts, and which reading the numbers support (every claim read that way reproduced); '' if none."""
    by_id = {v.claim.id: v for v in verdicts}
    read: dict[str, dict[str, Verdict]] = {}
    for v in verdicts:
        original = by_id.get(v.claim.restates)
        if original is not None:
            a, b = reading(v.claim, original.claim)
            read.setdefault(a, {})[original.claim.id] = original
            read.setdefault(b, {})[v.claim.id] = v
    if not read:
        return ""
    parts = []
    for name, judged in read.items():
        tally = ", ".join(f"{n} {k}" for k, n in Counter(v.verdict for v in judged.values()).items())
        parts.append(f"read as `{name}`: {tally} ({', '.join(judged)})")
    supported = [name for name, judged in read.items() if all(v.verdict == "reproduced" for v in judged.values())]
    verdict = (
        f"the numbers support reading it as {' and as '.join(f'`{n}`' for n in supported)}"
        if supported
        else "the numbers support neither reading yet"
    )
    return (
        f"Claims judged under two readings of one cell: {'; '.join(parts)}. A reading is supported when every claim read "
        f"that way is reproduced: {verdict}."
    )
