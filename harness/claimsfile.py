"""Claims files: the thesis's claims (baselines/thesis.toml) and an experiment file's own, parsed and validated.

A claim names a cell (algorithm, reward), the measure it is judged on, a budget and a rule
(harness.claims holds the rules and judges claims against stored runs). A claims file is TOML of
`[[claims]]` tables; an experiment file may carry its own (`[[claims]]`, or `claims_file`, a claims
file beside it), validated the same way and against the experiment's cells.
"""

from __future__ import annotations

import tomllib
from collections import Counter
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from harness.errors import InputError
from harness.spec import Experiment

THESIS = resources.files("baselines") / "thesis.toml"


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
    env: str = ""  # the env family of both cells, where the experiment runs the algorithm on several (her-lite); '': any
    than_metric: str = ""  # the compared cell's measure, when the thesis plotted another for it (default: metric)
    also: str = ""  # a second measure of the claim's cell, judged beside (the default, '', none)
    early: bool = False
    min_seeds: int = 2
    source: str = ""  # where the number comes from when it is not the thesis text (the author's public code)
    # The id of a claim this one restates with another reading of one of its cells: the same rule, the
    # cell (or the `than` cell) read as another algorithm (fig12: the thesis's "e2e" as RL, not as BC).
    restates: str = ""
    # `greater` only: a difference whose interval lies inside (-equivalence, equivalence) is "equivalent"
    # (no effect as large as this); 0: no such bound stated
    equivalence: float = 0.0


RULES = ("value", "at_least", "at_most", "greater", "not_greater")
_CLAIM_KEYS = {f.name for f in Claim.__dataclass_fields__.values()} - {"budget_unit", "than_metric"}


def parse_claims(text: str, source: str) -> list[Claim]:
    """The claims of a claims file (baselines/thesis.toml), validated: unknown keys and rules are errors."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"claims file {source} is not valid TOML ({exc})") from None
    if set(data) - {"claims"}:
        raise InputError(f"claims file {source} holds {sorted(set(data) - {'claims'})[0]!r}; it takes [[claims]] tables only")
    return claims_from(data.get("claims", []), source)


def claims_from(raws: Any, source: str) -> list[Claim]:
    """Claims from their TOML tables (a claims file's, or an experiment file's own), validated."""
    if not isinstance(raws, list | tuple):
        raise InputError(f"claims of {source} must be [[claims]] tables")
    claims = []
    for i, raw in enumerate(raws):
        if not isinstance(raw, dict):
            raise InputError(f"claim {i + 1} of {source} must be a table")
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
        if raw.get("equivalence") is not None and (
            raw["rule"] != "greater" or not isinstance(raw["equivalence"], int | float) or raw["equivalence"] <= 0
        ):
            raise InputError(f"{where}: 'equivalence' is a positive bound of a greater claim's difference")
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
    ids = Counter(c.id for c in claims)
    if twice := sorted(i for i, n in ids.items() if n > 1):
        raise InputError(f"claim {twice[0]} appears more than once in {source}")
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


def experiment_claims(exp: Experiment, shipped: list[Claim] | None = None) -> list[Claim]:
    """The claims an experiment is judged on: the shipped claims (baselines/thesis.toml) of the
    experiment it is judged as, then its own (`[[claims]]` in its file, and the claims file it names
    in `claims_file`), validated like the shipped ones; an own claim's `experiment` defaults to the
    experiment's name and must be it, and its cells must be the experiment's."""
    shipped = load_claims() if shipped is None else shipped
    out = [c for c in shipped if c.experiment == exp.judged_as]
    raws: list[tuple[list[dict[str, Any]], str]] = []
    if exp.own_claims:
        raws.append(([dict(r) for r in exp.own_claims], f"experiment file {exp.source}"))
    if exp.claims_file:
        path = Path(exp.claims_file)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"claims file {path} named by experiment file {exp.source} cannot be read ({exc})") from None
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"claims file {path} is not valid TOML ({exc})") from None
        raws.append(([dict(r) if isinstance(r, dict) else r for r in data.get("claims", [])], f"claims file {path}"))
    cells = {(label, reward) for label, _, reward in exp.cells()}
    for tables, source in raws:
        for raw in tables:
            if isinstance(raw, dict):
                raw.setdefault("experiment", exp.name)
        own = claims_from(tables, source)
        for c in own:
            if c.experiment != exp.name:
                raise InputError(f"claim {c.id} of {source} names experiment {c.experiment!r}; its claims judge {exp.name!r}")
            for cell in [(c.algorithm, c.reward)] + ([c.than] if c.than else []):
                if cell not in cells:
                    raise InputError(f"claim {c.id} of {source} judges {cell[0]} ({cell[1]}), which is no cell of experiment {exp.name}")
        if clash := sorted({c.id for c in own} & {c.id for c in out}):
            raise InputError(f"claim {clash[0]} of {source} has the id of another claim the experiment is judged on")
        out += own
    return out


def profile_claims(exp: Experiment, profile: str, claims: list[Claim]) -> list[Claim]:
    """The claims a profile's report judges: each whose cells the profile runs, and each whose cells no
    profile of the experiment runs (there it says "not run"). A claim on cells that only other profiles run
    is judged in their reports, not in this one too (her-lite: FetchReach's claims under quick, FetchPush's
    under push, each report apart), so a claim is never "not run" in one section and judged in another."""

    def runs(name: str, claim: Claim) -> bool:
        prof = exp.profiles[name]
        ran = {(label, reward) for label, env, reward in exp.cells() if claim.env in ("", env) and prof.includes(label, env, reward)}
        return all(cell in ran for cell in [(claim.algorithm, claim.reward)] + ([claim.than] if claim.than else []))

    return [c for c in claims if runs(profile, c) or not any(runs(name, c) for name in exp.profiles)]


def reading(claim: Claim, original: Claim) -> tuple[str, str]:
    """(the original's algorithm, the restating claim's) for the one cell the two read differently."""
    if claim.algorithm != original.algorithm:
        return original.algorithm, claim.algorithm
    assert claim.than is not None and original.than is not None, "parse_claims checked it"
    return original.than[0], claim.than[0]


def load_claims(path: Any = THESIS) -> list[Claim]:
    """The thesis's claims (baselines/thesis.toml, shipped with the package)."""
    return parse_claims(path.read_text(encoding="utf-8"), "baselines/thesis.toml" if path is THESIS else str(path))
