"""The thesis's claims (baselines/thesis.toml), an experiment file's own, and their verdicts against stored runs.

A claim names a cell, the measure the thesis plotted (its `metric`), a budget and a rule; `judge`
applies the rule to the 95% interval over seeds (Student-t of a mean, Welch of a difference, each
no narrower than the pooled evaluation episodes allow: see harness.stats) and, for a comparison of
two cells, to the exact permutation test at the same one-sided level (stats.ALPHA = 0.025), and
says which numbers decided it. The verdicts (VERDICTS), one rule each:

  reproduced                  the interval lies on the claim's side of its line (and the exact test agrees)
  contradicted (ours below)   the interval lies wholly on the other side, below the line (the exact test agrees)
  contradicted (ours above)   ... above it; `size` says by how much (ours - the line)
  equivalent                  a `greater` claim with an `equivalence` bound B: the difference's interval
                              lies inside (-B, B), so any effect is smaller than B
  underpowered                none of these: the interval straddles the line, or the exact test cannot
                              reach ALPHA at these seeds (its minimum p is shown); `seeds_needed` says how many would
  inconclusive at this budget the runs are shorter than the claim's budget, and the claim is not
                              `early` or not reproduced there (what it would be at this budget is in `why`)
  not run                     a cell of the claim has no complete runs (or none in the claim's budget unit)

A claim may name a second measure (`also`) that the harness has for the same cell: it is judged by
the same rule and shown beside, never instead. A run longer than the claim's budget is judged on
its curve at the budget, not on its last value.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from harness.claimsfile import RULES, THESIS, Claim, claims_from, experiment_claims, load_claims, parse_claims, profile_claims, reading
from harness.results import ExperimentRuns, Run, metric_bounds, value_at_budget
from harness.stats import (
    ALPHA,
    LOW_N,
    NAN,
    SEEDS_MAX,
    Estimate,
    clopper_pearson,
    difference_ci,
    improvement,
    mean_ci,
    newcombe,
    permutation_p,
    seeds_needed,
    seeds_split,
)
from harness.tables import format_cell

# The claims files (parsing, validation) live in harness.claimsfile; their names are re-exported here.
__all__ = [
    "ABOVE", "BELOW", "CLAIM_COLUMNS", "RULES", "THESIS", "VERDICTS", "Claim", "Verdict", "claim_rows", "claims_from",
    "evaluation_episodes", "experiment_claims", "judge", "load_claims", "parse_claims", "profile_claims", "reading", "readings",
    "tally",
]  # fmt: skip

CLAIM_COLUMNS = (
    "claim", "section", "figure", "text", "plotted", "metric", "budget", "rule", "thesis", "ours", "ci_low", "ci_high",
    "method", "n_seeds", "values", "p_value", "p_against", "p_min", "poi", "verdict", "size", "caveat", "seeds_needed",
    "why", "also", "also_ours", "also_low", "also_high", "also_verdict",
)  # fmt: skip
BELOW, ABOVE = "contradicted (ours below)", "contradicted (ours above)"
VERDICTS = ("reproduced", BELOW, ABOVE, "equivalent", "underpowered", "inconclusive at this budget", "not run")
RATE_TRIALS = ("success_rate", "flag_rate")  # rates of evaluation episodes (beside any "<stage>_success")
REFERENCES = ("expert", "random")  # reference policies: their rates are over every episode they play


def evaluation_episodes(run: Run, metric: str) -> int | None:
    """The evaluation episodes behind a run's rate `metric` (a success or flag rate, a stage's
    success): the spec's `eval_episodes`, or, for a reference policy, every episode it played; None
    for other metrics (progress, returns: their per-episode spread is not stored)."""
    if metric not in RATE_TRIALS and not metric.endswith("_success"):
        return None
    k = run.spec.get("eval_episodes")
    if k is None and run.spec.get("algorithm") in REFERENCES:
        k = run.summary.get("episodes")
    return int(k) if isinstance(k, int | float) and not isinstance(k, bool) and k > 0 else None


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
    size: float = math.nan  # ours - the claim's line (the threshold, band edge or margin), signed
    p_against: float = math.nan  # the exact one-sided p of the other direction (comparisons)
    needed: int | None = None  # seeds (per side) for 80% power at ALPHA, from the observed effect and spread
    values: tuple[tuple[float, ...], ...] = ()  # the per-seed values judged, per cell (a, then b for a comparison)
    split: tuple[str, ...] = ()  # the cells whose seeds split, with their values
    exceeds: bool = False  # an at_least claim with a numeric thesis value that ours lies wholly above

    @property
    def caveat(self) -> str:
        """'low n' where a cell has fewer than LOW_N seeds (the interval holds its coverage, but is
        wide); 'seeds split (...)' with the values of any cell whose seeds fall into two groups."""
        parts = ["low n"] if 0 < self.ours.n < LOW_N else []
        parts += [f"seeds split: {s}" for s in self.split]
        return "; ".join(parts)


def _g(x: float) -> str:
    return f"{x:.3g}"


def _line(rule: str, est: Estimate, claim: Claim) -> tuple[float, str]:
    """(the line the estimate is judged against, nearest edge for a value band; its words)."""
    if rule == "value":
        lo, hi = claim.thesis - claim.tolerance, claim.thesis + claim.tolerance
        return (lo if abs(est.mean - lo) <= abs(est.mean - hi) else hi), f"{claim.thesis:g} +- {claim.tolerance:g}"
    if rule in ("at_least", "at_most"):
        return claim.threshold, f"{claim.threshold:g}"
    return claim.margin, f"{claim.margin:g}"


def _decide(rule: str, est: Estimate, claim: Claim, p_for: float, p_against: float) -> tuple[str, str]:
    """(verdict, why) of the rule against the estimate's interval (and, for a comparison, the exact
    test of each direction at ALPHA), before the budget is considered."""
    lo, hi = est.low, est.high
    ours = f"[{_g(lo)}, {_g(hi)}]"
    if rule == "value":
        band_lo, band_hi = claim.thesis - claim.tolerance, claim.thesis + claim.tolerance
        band = f"{claim.thesis:g} +- {claim.tolerance:g}"
        if band_lo <= lo and hi <= band_hi:
            return "reproduced", f"interval {ours} lies inside {band}"
        if hi < band_lo:
            return BELOW, f"interval {ours} lies below {band}, by {_g(band_lo - est.mean)}"
        if lo > band_hi:
            return ABOVE, f"interval {ours} lies above {band}, by {_g(est.mean - band_hi)}"
        return "underpowered", f"interval {ours} straddles the edge of {band}"
    if rule == "at_least":
        t = claim.threshold
        if lo >= t:
            return "reproduced", f"interval {ours} is at or above {t:g}"
        if hi < t:
            return BELOW, f"interval {ours} is below {t:g}, by {_g(t - est.mean)}"
        return "underpowered", f"interval {ours} contains {t:g}"
    if rule == "at_most":
        t = claim.threshold
        if hi <= t:
            return "reproduced", f"interval {ours} is at or below {t:g}"
        if lo > t:
            return ABOVE, f"interval {ours} is above {t:g}, by {_g(est.mean - t)}"
        return "underpowered", f"interval {ours} contains {t:g}"
    m = claim.margin
    other = f"{claim.than[0]} ({claim.than[1]})" if claim.than else ""
    diff = f"difference to {other} {ours}"
    exact = (
        f"the exact test's smallest p at {est.n} seeds is {_g(est.p_min)}, above {ALPHA:g}"
        if est.p_min > ALPHA
        else f"its exact p {{p}} is above {ALPHA:g}"
    )
    above, below = lo > m, hi <= m
    if rule == "greater":
        if above:
            if p_for <= ALPHA:
                return "reproduced", f"{diff} is above {m:g}, exact p {_g(p_for)} <= {ALPHA:g}"
            return "underpowered", f"{diff} is above {m:g}, but " + exact.format(p=_g(p_for))
        if below and p_against <= ALPHA:
            return BELOW, f"{diff} is not above {m:g}, ours below it by {_g(m - est.mean)} (exact p of ours below {_g(p_against)})"
        if claim.equivalence and -claim.equivalence < lo and hi < claim.equivalence:
            b = claim.equivalence
            return "equivalent", f"{diff} lies inside +-{b:g}: no effect of {b:g} or more either way"
        if below:
            return "underpowered", f"{diff} is not above {m:g}, but " + exact.format(p=_g(p_against))
        return "underpowered", f"{diff} contains {m:g}"
    if below:
        if p_for <= ALPHA:
            return "reproduced", f"{diff} is not above {m:g}, exact p {_g(p_for)} <= {ALPHA:g}"
        return "underpowered", f"{diff} is not above {m:g}, but " + exact.format(p=_g(p_for))
    if above:
        if p_against <= ALPHA:
            return ABOVE, f"{diff} is above {m:g}, ours above it by {_g(est.mean - m)} (exact p of ours above {_g(p_against)})"
        return "underpowered", f"{diff} is above {m:g}, but " + exact.format(p=_g(p_against))
    return "underpowered", f"{diff} contains {m:g}"


def _spread(vals: list[float], trials: list[int | None]) -> tuple[float, float, int | None]:
    """(mean, per-seed standard deviation, mean episodes per seed): the sd no smaller than a
    seed's binomial noise where the episodes are known."""
    x = np.asarray(vals, dtype=float)
    sd = float(x.std(ddof=1)) if len(x) > 1 else 0.0
    k = None if any(t is None for t in trials) or not trials else int(round(sum(t for t in trials if t) / len(trials)))
    if k:
        p = float(x.mean())
        sd = max(sd, math.sqrt(max(p * (1 - p), 0.0) / k))
    return float(x.mean()), sd, k


def _needed(rule: str, est: Estimate, claim: Claim, cells: list[tuple[list[float], list[int | None]]]) -> int | None:
    """Seeds per side at which the claim would be decided with 80% power at ALPHA, if the truth were
    what we observe: the t test's (noncentral t, from the distance to the line and the spread), no
    fewer than the exact test needs (comparisons), nor than the pooled episodes' floor needs to clear
    the line at the observed rates."""
    line, _ = _line(rule, est, claim)
    distance = abs(est.mean - line)
    parts = [_spread(v, t) for v, t in cells]
    sd = math.sqrt(sum(p[1] ** 2 for p in parts) / len(parts))
    n = seeds_needed(distance, sd, groups=len(parts))
    if claim.equivalence and abs(est.mean) < claim.equivalence:  # or to show equivalence, at the nearer bound
        eq = seeds_needed(claim.equivalence - abs(est.mean), sd, groups=len(parts))
        if eq is not None and (n is None or eq < n):
            return eq
    episodes = [p[2] for p in parts if p[2] is not None]
    if n is None or len(episodes) < len(parts):
        return n
    for m in range(n, SEEDS_MAX + 1):  # the floor of m seeds' pooled episodes at the observed rates must clear the line
        counts = [(int(round(p[0] * k * m)), k * m) for p, k in zip(parts, episodes, strict=True)]
        low, high = clopper_pearson(*counts[0]) if len(parts) == 1 else newcombe(counts[0], counts[1])
        if (est.mean > line and low > line) or (est.mean < line and high < line):
            return m
    return None


def judge(claim: Claim, er: ExperimentRuns, metric: str = "") -> Verdict:
    """Apply the claim's rule to the stored runs, on its metric (or `metric`, for the second
    measure); why says which numbers decided it."""
    metric = metric or claim.metric
    cells = [(claim.algorithm, claim.reward, metric)]
    if claim.than:
        cells.append((*claim.than, claim.than_metric or metric))
    groups: list[tuple[list[Run], list[float], list[int | None]]] = []
    read_off, split = [], []
    for algorithm, reward, m in cells:
        runs = er.find_cell(algorithm, reward, claim.env)
        if not runs:
            return Verdict(claim, NAN, "not run", f"the experiment has no {algorithm} ({reward}) runs under profile {er.profile}")
        at_budget = [(value_at_budget(r, m, claim.budget_unit, claim.budget), r) for r in runs]
        vals = [v for (v, _), _ in at_budget if v is not None]
        trials = [evaluation_episodes(r, m) for (v, _), r in at_budget if v is not None]
        if any(off for (_, off), _ in at_budget):
            length = f"{runs[0].budget[1]}-{claim.budget_unit}"
            read_off.append(f"{algorithm} read at {claim.budget} {claim.budget_unit} on the curves of its {length} runs")
        if not vals:
            status = ", ".join(f"{n} {s}" for s, n in Counter(r.status for r in runs).items())
            why = f"{algorithm} ({reward}) has no complete run with {m} under profile {er.profile} ({status})"
            return Verdict(claim, NAN, "not run", why)
        if len(vals) < claim.min_seeds:
            why = f"{algorithm} ({reward}) has {len(vals)} complete run(s) with {m} of {len(runs)}; needs {claim.min_seeds}"
            return Verdict(claim, mean_ci(vals, metric_bounds(m), _known(trials)), "underpowered", why, values=(tuple(vals),))
        if seeds_split(vals, _known(trials), metric_bounds(m)):
            split.append(f"{algorithm} {_values(vals)}")
        groups.append((runs, vals, trials))
    values = tuple(tuple(g[1]) for g in groups)
    if claim.than:
        same = metric_bounds(cells[1][2]) == metric_bounds(metric)
        bounds = metric_bounds(metric) if same else None
        ta, tb = (_known(g[2]) for g in groups)
        a, b = groups[0][1], groups[1][1]
        est, poi = difference_ci(a, b, claim.margin, bounds, ta, tb), improvement(a, b)
        if claim.rule == "greater":
            p_for, p_against = est.p, permutation_p(b, a, -claim.margin)[0]
        else:  # not_greater: the claim's direction is ours below the margin
            p_for, p_against = permutation_p(b, a, -claim.margin)[0], est.p
        est = Estimate(est.mean, est.low, est.high, est.n, est.method, p_for, est.p_min)
    else:
        t = groups[0][2]
        est, poi = mean_ci(groups[0][1], metric_bounds(metric), _known(t)), NAN
        p_for = p_against = math.nan
    verdict, why = _decide(claim.rule, est, claim, p_for, p_against)
    line, _ = _line(claim.rule, est, claim)
    size = est.mean - line
    needed = _needed(claim.rule, est, claim, [(g[1], g[2]) for g in groups])
    exceeds = (
        claim.rule == "at_least" and isinstance(claim.thesis, int | float) and not isinstance(claim.thesis, bool) and est.low > claim.thesis
    )
    if exceeds:
        why += f"; ours exceeds the thesis's {claim.thesis:g} (interval low {_g(est.low)})"
    if read_off:
        why += f"; {'; '.join(read_off)}"
    also = judge(claim, er, claim.also) if claim.also and metric == claim.metric else None
    judged = Verdict(claim, est, verdict, why, poi, also, size, p_against, needed, values, tuple(split), exceeds)
    unit, _ = groups[0][0][0].budget
    if unit != claim.budget_unit:
        return replace(judged, verdict="not run", why=f"runs are budgeted in {unit}, the claim in {claim.budget_unit}; {why}")
    # Budgets compare in the claim's unit only: a compared cell counted otherwise (a reference
    # policy's episodes against a learner's steps) does not make the claim short of budget.
    short = []
    for runs, _, _ in groups:
        ran_unit, ran = runs[0].budget
        line_text = f"{runs[0].cell[0]} ran {ran} {ran_unit}"
        if ran_unit == claim.budget_unit and ran is not None and ran < claim.budget and line_text not in short:
            short.append(line_text)
    if short and not (claim.early and verdict == "reproduced"):
        why = f"{'; '.join(short)}, the claim is about {claim.budget} {claim.budget_unit}; at this budget {verdict}: {why}"
        return replace(judged, verdict="inconclusive at this budget", why=why)
    return judged


def _known(trials: list[int | None]) -> list[int] | None:
    """The evaluation episodes of every value, or None where any is unknown."""
    return None if any(t is None for t in trials) else [t for t in trials if t is not None]


def _values(vals: list[float]) -> str:
    return " ".join(format_cell(v) for v in vals)


def claim_rows(verdicts: list[Verdict]) -> list[dict[str, Any]]:
    """One row per verdict, with CLAIM_COLUMNS."""
    rows = []
    for v in verdicts:
        c, also = v.claim, v.also
        rows.append(
            {
                "claim": c.id, "section": c.section, "figure": c.figure, "text": c.text, "plotted": c.plotted, "metric": c.metric,
                "budget": f"{c.budget} {c.budget_unit}", "rule": c.rule, "thesis": c.thesis, "ours": v.ours.mean,
                "ci_low": v.ours.low, "ci_high": v.ours.high, "method": v.ours.method, "n_seeds": v.ours.n, "values": v.values,
                "p_value": v.ours.p, "p_against": v.p_against, "p_min": v.ours.p_min, "poi": v.poi.mean, "verdict": v.verdict,
                "size": v.size, "caveat": v.caveat, "seeds_needed": v.needed, "why": v.why,
                "also": c.also, "also_ours": also.ours.mean if also else None, "also_low": also.ours.low if also else None,
                "also_high": also.ours.high if also else None, "also_verdict": also.verdict if also else None,
            }
        )  # fmt: skip
    return rows


def tally(verdicts: list[Verdict]) -> str:
    """The verdicts counted in VERDICTS' order, the contradicted ones by direction, and how many
    reproduced claims lie wholly above the thesis's own number: '3 reproduced (1 above the thesis), 1 contradicted (ours above)'."""
    counts = Counter(v.verdict for v in verdicts)
    parts = []
    for name in VERDICTS:
        if counts[name]:
            extra = sum(v.exceeds for v in verdicts if v.verdict == name)
            parts.append(f"{counts[name]} {name}" + (f" ({extra} above the thesis's number)" if extra else ""))
    return ", ".join(parts)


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
