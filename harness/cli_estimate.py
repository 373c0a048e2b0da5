"""`rrlbench estimate`: what an experiment's sweep costs before it runs (harness/estimate.py), as lines.

Its arguments and output live here so that harness/cli.py only registers the command. harness/estimate.py
(and pandas, through the store's reader) loads when the command runs, not with every command's start.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from harness import registry, runner
from harness.resolve import resolve
from harness.resources import workers_of
from harness.schedule import Cluster, parse_cluster
from harness.spec import load_experiment

if TYPE_CHECKING:
    from harness.estimate import RunEstimate, SweepEstimate


def add_parser(sub: Any, folder: Callable[[str], str], positive_int: Callable[[str], int]) -> None:
    p = sub.add_parser("estimate", help="what an experiment's sweep costs: each run's time from the store's paces, the sweep's wall clock")
    p.add_argument("experiment", help="a built-in experiment name or a path to an experiment .toml")
    p.add_argument("--profile")
    p.add_argument("--seeds", type=positive_int)
    p.add_argument("--cluster", metavar="NODESxCPUS[,GPUS]", help="the nodes it runs on (GPUs per node); default: this machine's cores")
    p.add_argument(
        "--executor", choices=("local", "ray"), help="how it packs (default: the local pool on one node, Ray on more; see docs/cluster.md)"
    )
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="paces from runs made on this device")
    p.add_argument("--results", type=folder, default="results", help="the store whose runs give the paces, and skip when complete")
    p.add_argument("--all", action="store_true", help="count runs the store already holds too (the sweep into an empty store)")
    p.add_argument("--only", action="append", default=[], metavar="ALGORITHM", help="price only this algorithm's runs (repeatable)")


def cmd_estimate(args: argparse.Namespace) -> int:
    from harness.estimate import estimate

    reg = registry.load()
    exp = load_experiment(args.experiment)
    profile = args.profile or exp.default_profile
    every = [resolve(s, reg)[0] for s in exp.runs(profile, args.seeds)]  # as reproduce resolves them; nothing runs
    specs = runner.select(every, args.only, f"the {profile} profile of {exp.name}")
    local = None if args.executor is None else args.executor == "local"
    if args.cluster is None:
        cluster = Cluster(1, os.cpu_count() or 1, 0, local=local is not False)
    else:
        cluster = parse_cluster(args.cluster, local)
    if args.device == "cuda" and not cluster.gpus:
        from harness.errors import InputError

        raise InputError("--device cuda needs GPUs on the nodes: give them as --cluster NODESxCPUS,GPUS (e.g. 1x16,1)")
    root = Path(args.results)
    result = estimate(specs, root, cluster, reg, args.device, count_complete=args.all)
    print("\n".join(lines(result, f"{exp.name} ({profile})", root, args.device)))
    return 0


def _label(r: RunEstimate) -> tuple[str, str, str, str, int, int]:
    unit, budget = r.spec.budget
    return r.spec.label, r.spec.env, r.spec.reward, unit, int(budget or 0), workers_of(r.spec.config)


def lines(result: SweepEstimate, name: str, root: Path, device: str = "cpu") -> list[str]:
    """The estimate as printed: a header, a group of lines per (algorithm, env, budget, workers), the sweep."""
    from harness.estimate import duration, measure_command

    own = len(result.runs)
    skipped = f"{result.skipped} already complete in {root} (counted zero)" if result.skipped else f"none complete in {root} yet"
    out = [f"{name}: {own} runs, {skipped}; on {result.cluster}"]
    groups: dict[tuple[str, str, str, str, int, int], list[RunEstimate]] = {}
    for r in result.todo:
        groups.setdefault(_label(r), []).append(r)
    for (label, env, reward, unit, budget, workers), runs in groups.items():
        first = runs[0]
        head = f"  {len(runs)} x {label} on {env} ({reward}), {budget:,} {unit}" + (f", {workers} workers" if workers > 1 else "")
        reserves = f"{first.reserves.cpus} CPU{'s' if first.reserves.cpus > 1 else ''}"
        if first.reserves.gpus:
            reserves += f" and {first.reserves.gpus:g} GPU"
        if first.pace is None or first.seconds is None:
            on = f" made on {device}" if first.reserves.gpus else ""
            why = f"{root} holds no complete {first.spec.algorithm} run on {env}{on}"
            out.append(
                f"{head}: no pace ({why}); measure one: {measure_command(first.spec, root, device if first.reserves.gpus else 'cpu')}"
            )
            continue
        times = sorted(r.seconds for r in runs if r.seconds is not None)
        each = duration(times[0]) if duration(times[0]) == duration(times[-1]) else f"{duration(times[0])} to {duration(times[-1])}"
        out.append(f"{head}: about {each} each, reserving {reserves}")
        if resuming := [r for r in runs if r.done]:
            done = [f"{r.done:,}" for r in resuming]
            at = done[0] if len(done) == 1 else f"{', '.join(done[:-1])} and {done[-1]}"
            out.append(f"      ({len(resuming)} of them resume from their checkpoints, at {at} {unit}: only the rest is counted)")
        if first.pace.scaled_start_up(first.spec):
            once = f"{first.pace.budgets[0]:,.0f} {unit}" + (" per worker" if workers > 1 else "")
            out.append(f"      (its runs all had {once}: their start-up scales with the budget; a run of another budget sets it apart)")
        pace = first.pace
        fixed = f" after {pace.fixed_s:.0f} s of start-up" if pace.fixed_s >= 1 else ""
        used = f", {pace.used:.0%} of the budget used" if pace.used < 1 else ""
        n, timed = len(pace.runs), pace.by_cpu_time
        clock = "CPU time" if timed == n else "wall clock" if not timed else f"CPU time of {timed}, wall clock of {n - timed}"
        out.append(
            f"      pace {pace.rate:,.1f} env steps/s per worker{fixed}{used}, "
            f"from {n} run(s) of {pace.basis} on {pace.kinds()} (by their {clock})"
        )
    todo = len(result.todo)
    if not todo:
        out.append(f"sweep: nothing to run, every run is complete in {root}")
        return out
    counted = todo - len(result.missing)
    if not counted:
        out.append(f"sweep: {todo} runs to go; no estimate of its wall clock: none of them has a pace in {root}")
        return out
    out.append(
        f"sweep: {todo} runs to go; about {duration(result.wall_s)} wall on {result.cluster}, "
        f"{result.core_hours:,.1f} core-hours (CPUs reserved x time)"
    )
    if result.missing:
        out.append(f"  {len(result.missing)} of the {todo} runs have no pace and are left out of those figures; {counted} counted")
    return out
