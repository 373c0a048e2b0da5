"""A run spec checked against its algorithm and env family, every default filled in.

Everything is validated here, before anything runs, so bad input never reaches a plugin.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Any

from harness.errors import InputError
from harness.plugin import ADDED, INPUT_FILE, Algorithm
from harness.registry import Registry
from harness.spec import MAX_BUDGET, MAX_SEED, RunSpec, coerce, positive, run_id
from harness.store import CHECKPOINT, file_sha256


def resolve_config(algo: Algorithm, overrides: dict[str, Any], env: str | None = None) -> Any:
    """The algorithm's config dataclass with its defaults for `env` (`Algorithm.env_config`), then
    `overrides`, applied and type-checked."""
    hints = typing.get_type_hints(algo.config)
    names = [f.name for f in dataclasses.fields(algo.config)]
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        known = f"known keys: {', '.join(names)}" if names else "it takes no config keys"
        raise InputError(f"unknown config key {unknown[0]!r} for {algo.name}; {known}")
    values = {**algo.env_config.get(env or "", {}), **overrides}
    typed = {k: coerce(k, hints[k], v, algo.name) for k, v in values.items()}
    return algo.config(**typed)


# ---------------------------------------------------------------- run specs


def resolve(spec: RunSpec, registry: Registry) -> tuple[RunSpec, Any]:
    """Validate `spec` and fill in every default; returns the resolved spec and its config object."""
    algo = registry.algorithm(spec.algorithm)
    family = registry.env(spec.env)
    if spec.env not in algo.envs:
        raise InputError(f"{algo.name} does not run on {spec.env}; it runs on: {', '.join(algo.envs)}")
    if spec.reward not in family.rewards:
        raise InputError(f"unknown reward {spec.reward!r} for {spec.env}; known rewards: {', '.join(family.rewards)}")
    if spec.reward not in algo.envs[spec.env]:
        supported = ", ".join(algo.envs[spec.env])
        raise InputError(f"{algo.name} does not support reward {spec.reward!r} on {spec.env}; it supports: {supported}")
    if isinstance(spec.seed, bool) or not isinstance(spec.seed, int) or not 0 <= spec.seed <= MAX_SEED:
        raise InputError(f"seed must be a whole number from 0 to {MAX_SEED}, got {spec.seed!r}")
    if spec.episodes is not None and spec.steps is not None:
        raise InputError("give a budget in episodes or in steps, not both")
    unit, budget = spec.budget
    if budget is None:
        unit, budget = algo.budget_units[0], algo.default_budget
    budget = positive(unit, budget)
    if budget > MAX_BUDGET:
        raise InputError(f"a budget of {budget} {unit} is beyond the {MAX_BUDGET:.0e} a run may take (the thesis's largest is 10M steps)")
    if unit not in algo.budget_units:
        raise InputError(f"{algo.name} takes its budget in {' or '.join(algo.budget_units)}, not {unit}")
    eval_every = spec.eval_every if spec.eval_every is not None else algo.default_eval_every
    if eval_every is not None:
        positive("eval_every", eval_every)
    eval_episodes = spec.eval_episodes
    if eval_episodes is not None and algo.default_eval_episodes is None:
        raise InputError(f"{algo.name} does not take eval_episodes")
    eval_episodes = positive("eval_episodes", eval_episodes) if eval_episodes is not None else algo.default_eval_episodes
    config = resolve_config(algo, dict(spec.config), spec.env)
    files = {
        f.name: Path(getattr(config, f.name)) for f in dataclasses.fields(config) if f.metadata.get(INPUT_FILE) and getattr(config, f.name)
    }
    # Checked before validate, which reads them (a FIFO would block it).
    targets = {key: regular_file(key, path, algo.name) for key, path in files.items()}
    if algo.validate is not None:
        algo.validate(config)
    inputs = {key: file_sha256(target) for key, target in targets.items()}
    resolved = RunSpec(
        algorithm=spec.algorithm,
        env=spec.env,
        reward=spec.reward,
        seed=spec.seed,
        episodes=budget if unit == "episodes" else None,
        steps=budget if unit == "steps" else None,
        eval_every=eval_every,
        eval_episodes=eval_episodes,
        config=spec_config(config),
        inputs=inputs,
        variant=spec.variant,
    )
    return resolved, config


def spec_config(config: Any) -> dict[str, Any]:
    """A config as its resolved spec holds it: every field, but those added later (`plugin.added_field`)
    only when set away from their default, so that runs stored before they existed keep their ids."""
    out = dataclasses.asdict(config)
    for f in dataclasses.fields(config):
        if f.metadata.get(ADDED) and out[f.name] == f.default:
            del out[f.name]
    return out


MAX_INPUT_BYTES = 4 << 30  # a file a config names: larger than this is not a checkpoint of ours


def regular_file(key: str, path: Path, owner: str) -> Path:
    """The file config key `key` names (a run folder names its checkpoint.pt): a regular file, or one
    sentence. A missing file is left to the plugin's own check, which says what it expected."""
    target = path / CHECKPOINT if path.is_dir() else path
    if target.exists() or target.is_symlink():
        if not target.is_file():
            raise InputError(f"config key {key!r} of {owner} names {target}, which is not a regular file")
        if target.stat().st_size > MAX_INPUT_BYTES:
            raise InputError(f"config key {key!r} of {owner} names {target}, larger than {MAX_INPUT_BYTES >> 30} GiB")
    return target


MAX_DEPTH = 4  # a run needs a run that needs a run ...: deeper than this is a cycle


def needs(resolved: RunSpec, registry: Registry, depth: int = 0) -> dict[str, RunSpec]:
    """The resolved specs of the other runs `resolved` needs (`Algorithm.needs`), by name."""
    algo = registry.algorithm(resolved.algorithm)
    if algo.needs is None:
        return {}
    if depth >= MAX_DEPTH:
        raise InputError(f"{resolved.algorithm} needs runs that need runs {MAX_DEPTH} deep: the plugins' needs form a cycle")
    config = resolve_config(algo, dict(resolved.config), resolved.env)
    out = {}
    for name, spec in algo.needs(resolved, config).items():
        try:
            out[name] = resolve(spec, registry)[0]
        except InputError as exc:
            raise InputError(f"{resolved.algorithm} needs a {spec.algorithm} run that cannot run here ({exc})") from None
        needs(out[name], registry, depth + 1)  # their own needs resolve too (and a cycle is caught)
    return out


def dependencies(specs: list[RunSpec], registry: Registry) -> list[list[RunSpec]]:
    """The runs `specs` need, in waves: every run of a wave needs only runs of earlier waves. The
    first wave's runs need nothing; `specs` themselves are not in any wave unless another needs them."""
    levels: dict[str, tuple[int, RunSpec]] = {}

    def visit(spec: RunSpec, depth: int) -> None:
        for dep in needs(spec, registry).values():
            rid = run_id(dep)
            level = max(depth, levels.get(rid, (0, dep))[0])
            levels[rid] = (level, dep)
            visit(dep, depth + 1)

    for spec in specs:
        visit(spec, 0)
    deepest = max((lvl for lvl, _ in levels.values()), default=-1)
    return [[s for lvl, s in levels.values() if lvl == wave] for wave in range(deepest, -1, -1)]
