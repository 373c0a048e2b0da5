"""The thesis's claims (baselines/thesis.toml) and their verdicts against an experiment's stored runs.

A claim names a cell, a metric, a budget and a rule; `judge` applies the rule to the 95% interval
over seeds and says which numbers decided it.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from typing import Any

from harness.errors import InputError
from harness.results import ExperimentRuns, complete_values
from harness.stats import Estimate, difference_ci, mean_ci

THESIS = resources.files("baselines") / "thesis.toml"
CLAIM_COLUMNS = (
    "claim", "section", "figure", "text", "metric", "budget", "rule", "thesis", "ours", "ci_low", "ci_high",
    "n_seeds", "verdict", "why",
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
    """A claim judged: our estimate (of the difference, for greater and not_greater), one of VERDICTS, and why."""

    claim: Claim
    ours: Estimate
    verdict: str
    why: str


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


def judge(claim: Claim, er: ExperimentRuns) -> Verdict:
    """Apply the claim's rule to the stored runs; why says which numbers decided it."""
    nan = Estimate(math.nan, math.nan, math.nan, 0)
    cells = [(claim.algorithm, claim.reward)] + ([claim.than] if claim.than else [])
    groups = []
    for algorithm, reward in cells:
        runs = er.find_cell(algorithm, reward)
        if not runs:
            return Verdict(claim, nan, "inconclusive", f"the experiment has no {algorithm} ({reward}) runs under profile {er.profile}")
        vals = complete_values(runs, claim.metric)
        if len(vals) < claim.min_seeds:
            why = f"{algorithm} ({reward}) has {len(vals)} complete run(s) with {claim.metric} of {len(runs)}; needs {claim.min_seeds}"
            return Verdict(claim, mean_ci(vals), "inconclusive", why)
        groups.append((runs, vals))
    est = difference_ci(groups[0][1], groups[1][1]) if claim.than else mean_ci(groups[0][1])
    verdict, why = _decide(claim.rule, est, claim)
    unit, budget = groups[0][0][0].budget
    short = [f"{r[0].cell[0]} ran {ran} {r[0].budget[0]}" for r, _ in groups if (ran := r[0].budget[1]) is not None and ran < claim.budget]
    if unit != claim.budget_unit:
        return Verdict(claim, est, "inconclusive", f"runs are budgeted in {unit}, the claim in {claim.budget_unit}; {why}")
    if short and not (claim.early and verdict == "reproduced"):
        why = f"{'; '.join(short)}, the claim is about {claim.budget} {claim.budget_unit}; {why}"
        return Verdict(claim, est, "inconclusive at this budget", why)
    return Verdict(claim, est, verdict, why)


def claim_rows(verdicts: list[Verdict]) -> list[dict[str, Any]]:
    """One row per verdict, with CLAIM_COLUMNS."""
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
