"""Run and experiment specs: dataclasses, TOML loading, typed values and stable run ids.

Pure data: nothing here knows the plugins. Checking a spec against its algorithm and filling in
the defaults is harness/resolve.py's job.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from harness.errors import InputError

EXPERIMENTS = resources.files("harness") / "experiments"
PROFILES = ("smoke", "quick", "thesis")


@dataclass(frozen=True)
class RunSpec:
    """One run. Unset fields (None, missing config keys) take the algorithm's defaults on resolve."""

    algorithm: str
    env: str
    reward: str
    seed: int = 0
    episodes: int | None = None
    steps: int | None = None
    eval_every: int | None = None
    eval_episodes: int | None = None
    config: dict[str, Any] = field(default_factory=dict)
    # sha256 of each file a config key names (keys declared with plugin.input_file), filled on resolve:
    # a file replaced at the same path is another run. Left out of to_dict (and the run id) when empty.
    inputs: dict[str, str] = field(default_factory=dict)
    # The name of the grid variant it belongs to (an experiment's `variants`): a label for reports and
    # claims, never part of to_dict or the run id (the variant's config is).
    variant: str = ""

    @property
    def label(self) -> str:
        """What reports call its algorithm: `bc-e2e`, or `bc-e2e:gripper-scripted` for a grid variant."""
        return f"{self.algorithm}:{self.variant}" if self.variant else self.algorithm

    @property
    def budget(self) -> tuple[str, int | None]:
        """(unit, amount); the amount is None until the spec is resolved (then never)."""
        return ("episodes", self.episodes) if self.episodes is not None else ("steps", self.steps)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        del out["variant"]
        if not out["inputs"]:
            del out["inputs"]  # runs without input files keep the ids they had before inputs existed
        return out


# ---------------------------------------------------------------- values


MAX_SEEDS = 1000  # seeds of one experiment (each seed is a run per cell)
MAX_SEED = 2**31 - 1  # a run seed (it names a folder and seeds numpy and torch)
MAX_BUDGET = 10**9  # episodes or steps of one run: the thesis's largest is 10M steps


def positive(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"{name} must be a whole number, got {value!r}")
    if value <= 0:
        raise InputError(f"{name} must be positive, got {value}")
    return value


def coerce(key: str, kind: Any, value: Any, owner: str) -> Any:
    """A config value of the declared type; strings (from `--set`) are parsed."""
    wrong = InputError(f"config key {key!r} of {owner} expects {getattr(kind, '__name__', kind)}, got {value!r}")
    if kind is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        raise wrong
    if kind is int:
        if isinstance(value, str):
            try:
                return int(value)
            except ValueError:
                raise wrong from None
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise wrong
    if kind is float:
        if isinstance(value, str):
            try:
                number = float(value)
            except ValueError:
                raise wrong from None
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            number = float(value)
        else:
            raise wrong
        if not math.isfinite(number):
            raise InputError(f"config key {key!r} of {owner} must be a finite number, got {value!r}")
        return number
    if kind is str:
        if isinstance(value, str):
            return value
        raise wrong
    raise InputError(f"config key {key!r} of {owner} has a type the harness cannot set ({kind})")


def cell_prefix(algorithm: str, env: str, reward: str) -> str:
    """The start of every run id of one cell (algorithm, env, reward), before the seed."""
    return f"{algorithm}_{env}_{reward}_s"


def run_id(resolved: RunSpec) -> str:
    """Stable id of a resolved spec: readable prefix, then a hash of every field."""
    canonical = json.dumps(resolved.to_dict(), sort_keys=True, separators=(",", ":"))
    digest = hashlib.sha256(canonical.encode()).hexdigest()[:12]
    return f"{cell_prefix(resolved.algorithm, resolved.env, resolved.reward)}{resolved.seed}_{digest}"


def parse_sets(pairs: list[str]) -> dict[str, str]:
    """`--set KEY=VALUE` pairs as a dict of strings (typed later against the config)."""
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set expects KEY=VALUE, got {pair!r}")
        out[key.strip()] = value.strip()
    return out


# ---------------------------------------------------------------- experiments

_RUN_KEYS = {"episodes", "steps", "eval_every", "eval_episodes", "config"}
_VARIANT = re.compile(r"^[a-z0-9][a-z0-9-]*$")


@dataclass(frozen=True)
class Grid:
    algorithms: tuple[str, ...]
    env: str
    rewards: tuple[str, ...]
    # Named config variants of every algorithm of the grid (an ablation), each a cell of its own
    # labelled `algorithm:name`; empty: each algorithm once, with the profile's config.
    variants: tuple[tuple[str, dict[str, Any]], ...] = ()

    def labelled(self) -> list[tuple[str, str, str, dict[str, Any]]]:
        """(label, algorithm, variant name, variant config) of each algorithm (and variant), in file order."""
        out = []
        for a in self.algorithms:
            for name, config in self.variants or (("", {}),):
                out.append((f"{a}:{name}" if name else a, a, name, config))
        return out


@dataclass(frozen=True)
class Profile:
    """Budget and evaluation settings for every run, with optional per-algorithm overrides."""

    description: str
    settings: dict[str, Any]
    algorithms: dict[str, dict[str, Any]]
    seeds: int | None = None  # overrides the experiment's seeds (a CI profile may run fewer)
    # Only these cells of the grid, as "algorithm/env" (every reward of it) or "algorithm/env/reward";
    # empty: the whole grid (a short profile may run a part of it, with the same specs as a full one).
    cells: tuple[str, ...] = ()
    # Reported on its own under this name (tables/NAME, figures/NAME, a REPORT.md section of its own)
    # instead of in the experiment's section; empty: the experiment's section (the profile with most runs).
    report: str = ""
    # Seeds of some algorithms, under the profile's (a costly algorithm may run fewer); `--seeds` overrides both.
    algorithm_seeds: dict[str, int] = field(default_factory=dict)

    def includes(self, algorithm: str, env: str, reward: str) -> bool:
        return not self.cells or f"{algorithm}/{env}" in self.cells or f"{algorithm}/{env}/{reward}" in self.cells


@dataclass(frozen=True)
class Tolerances:
    """How `rrlbench compare` judges a change: experiment-level, not part of any RunSpec or run id.

    Algorithms not listed in `approximate` are single-process and bit-reproducible: any difference
    in their figures or metrics counts. For the approximate ones a figure moved when it differs by
    more than `metrics[figure]` (or `default`). `ignore` columns (wall clock) are never compared.
    """

    approximate: tuple[str, ...] = ()
    metrics: dict[str, float] = field(default_factory=dict)
    default: float = 0.0
    ignore: tuple[str, ...] = ("wall_s", "metrics_sha256")
    # Bit-identity holds on one kind of CPU: torch's and MKL's kernels take other code paths on
    # another (AVX2 against AVX-512). Runs of an exact algorithm made on different CPUs are judged
    # with `metrics[figure]` where it is given, else with this tolerance, and the comparison says so.
    other_cpu: float = 0.0

    def tolerance(self, metric: str) -> float:
        return self.metrics.get(metric, self.default)


@dataclass(frozen=True)
class Experiment:
    name: str
    description: str
    grids: tuple[Grid, ...]
    seeds: int
    default_profile: str
    profiles: dict[str, Profile]
    source: str
    tolerances: Tolerances = field(default_factory=Tolerances)
    claims: str = ""  # judge it on this experiment's claims in baselines/thesis.toml (default: its own name's)
    # Claims of its own (harness.claims validates them like baselines/thesis.toml's): `[[claims]]` tables
    # in the file, and/or `claims_file`, a claims file beside it (its path resolved here).
    own_claims: tuple[dict[str, Any], ...] = ()
    claims_file: str = ""

    def report_name(self, profile: str) -> str:
        """The folder (under tables/ and figures/) and REPORT.md heading of a profile's report."""
        return self.profiles[profile].report or self.name

    @property
    def reported_apart(self) -> list[str]:
        """The profiles reported under a name of their own (`report = ...`), never in the experiment's section."""
        return [p for p, prof in self.profiles.items() if prof.report]

    @property
    def judged_as(self) -> str:
        """The experiment name its claims and figure layout are looked up by."""
        return self.claims or self.name

    def cells(self) -> list[tuple[str, str, str]]:
        """(algorithm, env, reward) of every grid cell, in file order."""
        return list(dict.fromkeys((label, g.env, r) for g in self.grids for label, *_ in g.labelled() for r in g.rewards))

    def runs(self, profile: str | None = None, seeds: int | None = None) -> list[RunSpec]:
        """The grid expanded for a profile: algorithms x rewards x seeds, in file order."""
        name = profile or self.default_profile
        if name not in self.profiles:
            raise InputError(f"experiment {self.name} has no profile {name!r}; profiles: {', '.join(self.profiles)}")
        prof = self.profiles[name]
        n_seeds = positive("--seeds", seeds) if seeds is not None else prof.seeds or self.seeds
        if n_seeds > MAX_SEEDS:
            raise InputError(f"{n_seeds} seeds is more than the {MAX_SEEDS} an experiment may run")
        specs = []
        for grid in self.grids:
            for label, algorithm, variant, overrides in grid.labelled():
                settings = _merge(prof.settings, prof.algorithms.get(algorithm, {}))
                config = {**settings.pop("config"), **overrides}
                cell_seeds = n_seeds if seeds is not None else min(prof.algorithm_seeds.get(algorithm, n_seeds), MAX_SEEDS)
                for reward in grid.rewards:
                    if not prof.includes(label, grid.env, reward):
                        continue
                    for seed in range(cell_seeds):
                        specs.append(RunSpec(algorithm, grid.env, reward, seed, config=config, variant=variant, **settings))
        return specs


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Profile settings with an algorithm's overrides; a budget in one unit replaces the other."""
    merged = {**base, **over}
    for unit, other in (("episodes", "steps"), ("steps", "episodes")):
        if unit in over:
            merged.pop(other, None)
    merged["config"] = {**base.get("config", {}), **over.get("config", {})}
    return merged


def _table(data: Any, where: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise InputError(f"{where} must be a table")
    return data


def _strings(data: Any, where: str) -> tuple[str, ...]:
    if not isinstance(data, list) or not data or not all(isinstance(x, str) for x in data):
        raise InputError(f"{where} must be a non-empty list of names")
    return tuple(data)


def _run_settings(data: Any, where: str) -> dict[str, Any]:
    data = _table(data, where)
    unknown = sorted(set(data) - _RUN_KEYS)
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} in {where}; allowed: {', '.join(sorted(_RUN_KEYS))}")
    if "config" in data:
        _table(data["config"], f"{where}.config")
    return data


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise InputError(f"{where} must be a number >= 0, got {value!r}")
    return float(value)


def _tolerances(data: Any, where: str) -> Tolerances:
    data = _table(data, f"tolerances of {where}")
    allowed = {"approximate", "metrics", "default", "ignore", "other_cpu"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} in tolerances of {where}; allowed: {', '.join(sorted(allowed))}")
    metrics = {
        k: _number(v, f"tolerance of {k} in {where}") for k, v in _table(data.get("metrics", {}), f"tolerances.metrics of {where}").items()
    }
    out = Tolerances(
        metrics=metrics,
        default=_number(data.get("default", 0.0), f"tolerances.default of {where}"),
        other_cpu=_number(data.get("other_cpu", 0.0), f"tolerances.other_cpu of {where}"),
    )
    for key in ("approximate", "ignore"):
        if key in data:
            names = data[key]
            if not isinstance(names, list) or not all(isinstance(x, str) for x in names):
                raise InputError(f"tolerances.{key} of {where} must be a list of names")
            out = (
                dataclasses.replace(out, approximate=tuple(names))
                if key == "approximate"
                else dataclasses.replace(out, ignore=tuple(names))
            )
    return out


def parse_experiment(text: str, source: str) -> Experiment:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"experiment file {source} is not valid TOML ({exc})") from None
    where = f"experiment file {source}"
    allowed = {"name", "description", "grid", "seeds", "default_profile", "profiles", "tolerances", "claims", "claims_file"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} in {where}; allowed: {', '.join(sorted(allowed))}")
    for key in ("name", "grid", "profiles"):
        if key not in data:
            raise InputError(f"{where} has no {key!r}")
    grids_raw = data["grid"] if isinstance(data["grid"], list) else [data["grid"]]
    grids = []
    for i, g in enumerate(grids_raw):
        g = _table(g, f"grid {i + 1} of {where}")
        extra = sorted(set(g) - {"algorithms", "env", "rewards", "variants"})
        if extra or "env" not in g or not isinstance(g["env"], str):
            raise InputError(f"grid {i + 1} of {where} needs exactly 'algorithms', 'env' and 'rewards' (and optionally 'variants')")
        variants = []
        for vname, vconfig in _table(g.get("variants", {}), f"variants of grid {i + 1} of {where}").items():
            if not _VARIANT.match(vname):
                raise InputError(f"variant {vname!r} of grid {i + 1} of {where} must be lower-case letters, digits and '-'")
            variants.append((vname, dict(_table(vconfig, f"variant {vname} of grid {i + 1} of {where}"))))
        grids.append(
            Grid(
                _strings(g.get("algorithms"), f"grid {i + 1} algorithms"),
                g["env"],
                _strings(g.get("rewards"), f"grid {i + 1} rewards"),
                tuple(variants),
            )
        )
    cells = [(label, g.env, r) for g in grids for label, *_ in g.labelled() for r in g.rewards]
    if twice := sorted({c for c in cells if cells.count(c) > 1}):
        raise InputError(f"{where} names the cell {'/'.join(twice[0])} more than once")
    named = {a for g in grids for a in g.algorithms}
    profiles = {}
    for pname, p in _table(data["profiles"], f"profiles of {where}").items():
        p = dict(_table(p, f"profile {pname} of {where}"))
        description = p.pop("description", "")
        n_seeds = positive(f"seeds in profile {pname} of {where}", p.pop("seeds")) if "seeds" in p else None
        per_algo_raw = {
            a: dict(_table(s, f"profile {pname}.algorithms.{a}"))
            for a, s in _table(p.pop("algorithms", {}), f"profile {pname}.algorithms").items()
        }
        algo_seeds = {
            a: positive(f"seeds of {a} in profile {pname} of {where}", s.pop("seeds")) for a, s in per_algo_raw.items() if "seeds" in s
        }
        per_algo = {a: _run_settings(s, f"profile {pname}.algorithms.{a}") for a, s in per_algo_raw.items()}
        if stray := sorted(set(per_algo) - named):
            raise InputError(f"profile {pname} of {where} sets {stray[0]!r}, which is in no grid")
        only = _strings(p.pop("cells"), f"cells of profile {pname} of {where}") if "cells" in p else ()
        known = {f"{a}/{e}" for a, e, _ in cells} | {"/".join(c) for c in cells}
        if stray := sorted(set(only) - known):
            raise InputError(
                f"profile {pname} of {where} names the cell {stray[0]!r}, which is in no grid (cells are algorithm/env[/reward])"
            )
        report = p.pop("report", "")
        if report and (not isinstance(report, str) or not _VARIANT.match(report) or report == data["name"]):
            raise InputError(
                f"report of profile {pname} of {where} must be a name of lower-case letters, digits and '-' other than the experiment's"
            )
        settings = _run_settings(p, f"profile {pname} of {where}")
        profiles[pname] = Profile(str(description), settings, per_algo, n_seeds, only, report, algo_seeds)
    if not profiles:
        raise InputError(f"{where} defines no profiles")
    default = data.get("default_profile", "quick" if "quick" in profiles else next(iter(profiles)))
    if default not in profiles:
        raise InputError(f"default_profile {default!r} of {where} is not one of its profiles")
    seeds = positive(f"seeds in {where}", data.get("seeds", 1))
    tolerances = _tolerances(data.get("tolerances", {}), where)
    raw_claims = data.get("claims", "")
    own: tuple[dict[str, Any], ...] = ()
    if isinstance(raw_claims, list):  # [[claims]] of its own
        own, raw_claims = tuple(_table(c, f"claim {i + 1} of {where}") for i, c in enumerate(raw_claims)), ""
    elif not isinstance(raw_claims, str):
        raise InputError(f"claims of {where} must be a built-in experiment's name or [[claims]] tables")
    claims_file = data.get("claims_file", "")
    if not isinstance(claims_file, str):
        raise InputError(f"claims_file of {where} must be a path (relative to the experiment file)")
    if claims_file:
        claims_file = str(Path(source).parent / claims_file)
    return Experiment(
        str(data["name"]), str(data.get("description", "")), tuple(grids), seeds, default, profiles, source, tolerances,
        raw_claims, own, claims_file,
    )  # fmt: skip


def load_experiment(name_or_path: str) -> Experiment:
    """A built-in experiment by name (harness/experiments/NAME.toml) or an experiment file by path."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise InputError(f"experiment file {name_or_path} does not exist")
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"experiment file {name_or_path} cannot be read ({exc})") from None
        exp = parse_experiment(text, str(path))
        same_name = EXPERIMENTS / f"{exp.name}.toml"
        if same_name.is_file() and same_name.read_text() != text:
            raise InputError(
                f"experiment file {name_or_path} is named {exp.name!r} like a built-in experiment (its tables would replace the "
                f"built-in's); give it a name of its own (claims = {exp.name!r} judges it on the built-in's claims)"
            )
        return exp
    builtin = EXPERIMENTS / f"{name_or_path}.toml"
    if not builtin.is_file():
        raise InputError(f"unknown experiment {name_or_path!r}; known experiments: {', '.join(builtin_experiments())}")
    return parse_experiment(builtin.read_text(), name_or_path)


def builtin_experiments() -> list[str]:
    return sorted(p.name[: -len(".toml")] for p in EXPERIMENTS.iterdir() if p.name.endswith(".toml"))
