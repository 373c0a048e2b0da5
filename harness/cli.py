"""`rrlbench`: argument parsing and one-line errors; the work is done by the layers below.

Exit codes: 0 success, 1 a run failed, 2 bad input (one sentence on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from harness import cli_estimate, registry, runner
from harness.atomic import atomic_write_text
from harness.envs import FAMILIES, headline_metrics
from harness.errors import InputError, Interrupted
from harness.export import FORMATS
from harness.resolve import resolve
from harness.spec import MAX_SEED, RunSpec, builtin_experiments, load_experiment, parse_sets
from harness.store import Store
from harness.telemetry import OPTION_KEYS, split_options

SUMMARY_FIELDS = ("episodes", "env_steps", *headline_metrics(), "wall_s")  # the figures a run's line shows


class Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as an InputError (one sentence, exit 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise InputError(f"{message} (see '{self.prog} --help')")


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return value


def folder(text: str) -> str:
    """A results folder: a non-empty path the file system can name (UTF-8)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must name a folder, got an empty path")
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise argparse.ArgumentTypeError(f"must be a UTF-8 path, got {text.encode('utf-8', 'surrogateescape')!r}") from None
    return text


def seed_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must lie in 0..{MAX_SEED}, got {value}")
    return value


def build_parser() -> Parser:
    parser = Parser(prog="rrlbench", description="Reproducibility benchmark harness for Reactive RL for Robotic Manipulation.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    p = sub.add_parser("list", help="algorithms, env families and experiments")
    p.add_argument("--json", action="store_true", help="machine-readable output")

    p = sub.add_parser("run", help="run one spec")
    p.add_argument("algorithm")
    p.add_argument("--env", required=True)
    p.add_argument("--reward", help="reward setting (default: the env's first)")
    p.add_argument("--seed", type=seed_int, default=0)
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--episodes", type=positive_int)
    budget.add_argument("--steps", type=positive_int)
    p.add_argument("--eval-every", type=positive_int, help="evaluation points every N budget units (default: the algorithm's)")
    p.add_argument("--eval-episodes", type=positive_int, help="episodes per evaluation point (default: the algorithm's)")
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override; or record_rollouts=N, record_every=K, record=false",
    )
    p.add_argument("--results", type=folder, default="results")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")

    p = sub.add_parser("reproduce", help="run an experiment's grid under a profile")
    p.add_argument("experiment", help="a built-in experiment name or a path to an experiment .toml")
    p.add_argument("--profile")
    p.add_argument("--seeds", type=positive_int)
    p.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1, help="cores the sweep may use (at most the cores, or 2)")
    p.add_argument("--oversubscribe", action="store_true", help="allow more --workers than this machine has cores")
    p.add_argument("--executor", choices=runner.EXECUTORS, default="local")
    p.add_argument("--address", help="a running Ray cluster (with --executor ray); default: a new local instance")
    p.add_argument("--results", type=folder, default="results")
    p.add_argument("--no-run", action="store_true", help="run nothing: write the table of what the store holds")
    p.add_argument(
        "--set", dest="sets", action="append", default=[], metavar="KEY=VALUE", help="record_rollouts=N, record_every=K, record=false"
    )
    p.add_argument("--no-report", action="store_true", help="do not rebuild the experiment's report afterwards")
    p.add_argument("--only", action="append", default=[], metavar="ALGORITHM", help="run only this algorithm's runs (repeatable)")
    p.add_argument(
        "--compare-with",
        type=folder,
        metavar="DIR",
        help="afterwards, set the sweep's runs against the same runs in another store (e.g. the committed ./results)",
    )

    p = sub.add_parser("report", help="tables, figures and the thesis comparison from the stored runs")
    p.add_argument("experiment", nargs="?", help="a built-in experiment name or a path to an experiment .toml (default: every one stored)")
    p.add_argument("--profile", help="the profile whose runs to report (default: the one with most runs stored)")
    p.add_argument("--results", type=folder, default="results")

    p = sub.add_parser("compare", help="compare two results stores run by run; exit 1 if a result moved")
    p.add_argument("baseline", help="the results folder to compare against")
    p.add_argument("candidate", help="the results folder compared")
    p.add_argument("experiment", nargs="?", help="only this experiment's grid, judged with its [tolerances]")
    p.add_argument("--strict", action="store_true", help="a run on one side only also counts as moved")
    p.add_argument("--out", help="folder for the CSV/Markdown tables (default: none written; both stores are only read)")

    p = sub.add_parser("view", help="open a run's recording, or an experiment's runs side by side, in the Rerun viewer")
    p.add_argument("target", metavar="RUN_ID|EXPERIMENT")
    p.add_argument("--results", type=folder, default="results")
    p.add_argument("--profile", help="only this profile's runs of the experiment (default: every profile's runs in the store)")
    p.add_argument("--seeds", type=positive_int, help="the experiment's runs for this many seeds (default: its own)")
    p.add_argument("--no-spawn", action="store_true", help="print the recordings' paths instead of opening the viewer")

    p = sub.add_parser("export", help="export a run's or an experiment's metrics to TensorBoard event files or an MLflow file store")
    p.add_argument("target", metavar="RUN_ID|EXPERIMENT")
    p.add_argument("--to", required=True, choices=FORMATS)
    p.add_argument("--out", type=folder, help="the export folder (default: exports/TARGET/FORMAT; a run exported again is replaced)")
    p.add_argument("--results", type=folder, default="results")
    p.add_argument("--profile", help="only this profile's runs of the experiment (default: every profile's runs in the store)")
    p.add_argument("--seeds", type=positive_int, help="the experiment's runs for this many seeds (default: its own)")
    cli_estimate.add_parser(sub, folder, positive_int)
    return parser


# ---------------------------------------------------------------- commands


def cmd_list(args: argparse.Namespace) -> int:
    reg = registry.load()
    data: dict[str, Any] = {
        "algorithms": {
            a.name: {"envs": {e: list(r) for e, r in a.envs.items()}, "budget_units": list(a.budget_units), "description": a.description}
            for a in sorted(reg.algorithms.values(), key=lambda a: a.name)
        },
        "broken_plugins": reg.broken,
        "envs": {f.name: {"rewards": list(f.rewards), "description": f.description} for f in FAMILIES.values()},
        "experiments": {name: sorted(load_experiment(name).profiles) for name in builtin_experiments()},
    }
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    print("algorithms:")
    for name, a in data["algorithms"].items():
        envs = "; ".join(f"{e} ({', '.join(r)})" for e, r in a["envs"].items())
        print(f"  {name:<22} {envs:<40} {a['description']}")
    for name, why in reg.broken.items():
        print(f"  {name:<22} BROKEN: {why}")
    print("envs:")
    for name, f in data["envs"].items():
        print(f"  {name:<22} rewards: {', '.join(f['rewards'])}")
    print("experiments:")
    for name, profiles in data["experiments"].items():
        print(f"  {name:<22} profiles: {', '.join(profiles)}")
    return 0


def print_budget_notes(specs: list[RunSpec], store: Store) -> None:
    """A note on stderr for each budget far beyond the thesis's, with the time the store's runs predict."""
    from harness.estimate import budget_notes

    for line in budget_notes(specs, store.root):
        print(line, file=sys.stderr)


def show(outcome: runner.Outcome, store: Store) -> None:
    """The outcome's notes on stderr, then its one line on stdout."""
    for note in outcome.notes:
        print(f"note: {outcome.run_id}: {note}", file=sys.stderr)
    print(describe(outcome, store))


def describe(outcome: runner.Outcome, store: Store) -> str:
    where = store.run_dir(outcome.run_id)
    if outcome.status == "failed":
        return f"FAILED {outcome.run_id}: {outcome.error} (see {where / 'failed.json'})"
    if outcome.status == "pending":
        return f"PENDING {outcome.run_id}: not run yet, or unfinished"
    summary = outcome.summary or {}
    figures = " ".join(
        f"{k}={summary[k]:.3f}" if isinstance(summary[k], float) else f"{k}={summary[k]}" for k in SUMMARY_FIELDS if k in summary
    )
    verb = "already complete, nothing to do:" if outcome.status == "skipped" else "done"
    return f"{verb} {outcome.run_id}: {figures} -> {where}"


def check_device(device: str) -> None:
    """Refuse a CUDA run on a machine without CUDA before anything is stored."""
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise InputError("--device cuda was asked for, but torch finds no CUDA device on this machine")


def cmd_run(args: argparse.Namespace) -> int:
    reg = registry.load()
    env = reg.env(args.env)
    config, record = split_options(parse_sets(args.sets))
    spec = RunSpec(
        algorithm=args.algorithm,
        env=args.env,
        reward=args.reward or env.rewards[0],
        seed=args.seed,
        episodes=args.episodes,
        steps=args.steps,
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        config=config,
    )
    resolved, _ = resolve(spec, reg)
    check_device(args.device)
    store = Store(args.results)
    store.check_writable()
    print_budget_notes([resolved], store)
    with store.lock(f"rrlbench run {args.algorithm}"):
        outcome = runner.execute(resolved, str(store.root), args.device, record)
    show(outcome, store)
    return 1 if outcome.status == "failed" else 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    runner.warm_pool(args.executor, args.workers)
    reg = registry.load()
    exp = load_experiment(args.experiment)
    profile = args.profile or exp.default_profile
    if args.compare_with and Path(args.compare_with).resolve() == Path(args.results).resolve():
        raise InputError("--compare-with names the store the sweep writes to; give another results folder (e.g. the committed ./results)")
    if args.address and args.executor != "ray":
        raise InputError("--address names a Ray cluster: give it with --executor ray")
    cores = max(os.cpu_count() or 1, 2)
    if args.executor == "local" and args.workers > cores and not args.oversubscribe:
        raise InputError(f"--workers {args.workers} is more than this machine's {cores} cores; add --oversubscribe if you mean it")
    config, record = split_options(parse_sets(args.sets))
    if config:
        raise InputError(f"reproduce --set takes the recording options only ({', '.join(OPTION_KEYS)}), not {next(iter(config))!r}")
    every = [resolve(s, reg)[0] for s in exp.runs(profile, args.seeds)]  # validate all before any runs
    specs = runner.select(every, args.only, f"the {profile} profile of {exp.name}")
    store = Store(args.results)
    tables = store.table_dir(exp.report_name(profile))
    store.check_writable()
    print_budget_notes(specs, store)
    if args.no_run:
        outcomes = runner.stored(specs, str(store.root))
    else:
        workers = f"{args.workers} {args.executor} workers"
        with store.lock(f"rrlbench reproduce {exp.name} --profile {profile}"):
            print(f"{exp.name} ({profile}): {len(specs)} runs, {workers}, results in {store.root}", file=sys.stderr)
            outcomes = runner.sweep(
                specs, str(store.root), workers=args.workers, executor=args.executor, address=args.address, record=record
            )
    for o in outcomes:
        show(o, store)
    atomic_write_text(tables / "runs.csv", runner.profile_table(every, outcomes, str(store.root), profile))
    count = {s: sum(o.status == s for o in outcomes) for s in ("done", "skipped", "failed", "pending")}
    summary = f"{count['done']} ran, {count['skipped']} already complete, {count['failed']} failed"
    if count["pending"]:
        summary += f", {count['pending']} pending"
    print(f"{summary}; table: {tables / 'runs.csv'}")
    if not args.no_report:
        from harness import report

        try:
            verdicts = report.report_experiment(store.root, exp, profile)
        except InputError as exc:  # nothing of the experiment stored yet: the sweep's outcome stands
            print(f"note: no report: {exc}", file=sys.stderr)
        else:
            show_report(exp.report_name(profile), verdicts, store, {(s.label, s.reward) for s in specs})
    agree = True
    if args.compare_with:
        from harness import compare

        try:
            check = compare.check_runs(Path(args.compare_with), store.root, exp, {o.run_id for o in outcomes if o.status != "failed"})
        except InputError as exc:
            print(f"note: no comparison: {exc}", file=sys.stderr)
        else:
            print("\n".join(check.lines))
            agree = check.agree
    return 1 if count["failed"] or not agree else 0


def show_report(name: str, verdicts: list[Any], store: Store, ran: set[tuple[str, str]] | None = None) -> None:
    """The claims' verdicts, one a line; with `ran` (the sweep's (label, reward) cells), the claims on
    cells the sweep did not run are counted in one line instead (a profile of part of the grid)."""
    shown = verdicts
    if ran is not None:
        shown = [v for v in verdicts if (v.claim.algorithm, v.claim.reward) in ran and (v.claim.than is None or v.claim.than in ran)]
    for v in shown:
        verdict = v.verdict + (f" ({v.caveat})" if v.caveat else "")
        also = f" [{v.claim.also}: {v.also.verdict}]" if v.also else ""
        print(f"  {v.claim.id:<36} {verdict:<36} {v.why}{also}")
    if left := len(verdicts) - len(shown):
        print(f"  ({left} more claim(s) of {name} judge cells this profile does not run: see the report)")
    print(f"report: {store.root / 'REPORT.md'} (tables in {store.table_dir(name)}, figures in {store.root / 'figures' / name})")


def cmd_report(args: argparse.Namespace) -> int:
    from harness import report
    from harness.results import experiments_in

    store = Store(args.results)
    experiments = [load_experiment(args.experiment)] if args.experiment else experiments_in(store.root)
    for exp in experiments:
        apart = exp.reported_apart  # each reported on its own, where it has runs
        shared: list[str | None] = [None] if len(apart) < len(exp.profiles) else []  # the experiment's own section
        profiles = [args.profile] if args.profile else [*shared, *apart]
        missing: list[InputError] = []
        for profile in profiles:
            try:
                verdicts = report.report_experiment(store.root, exp, profile)
            except InputError as exc:
                missing.append(exc)
                continue
            name = exp.report_name(profile) if profile else exp.name
            print(f"{name}:")
            show_report(name, verdicts, store)
        if len(missing) == len(profiles):
            raise missing[0]
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from harness import compare

    exp = load_experiment(args.experiment) if args.experiment else None
    if Path(args.baseline).resolve() == Path(args.candidate).resolve():
        print(
            f"note: baseline and candidate are the same results folder ({args.baseline}): every run is compared with itself",
            file=sys.stderr,
        )
    out = Path(args.out) if args.out else None  # a comparison reads both stores and writes into neither
    if out is not None and out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; give a folder for the tables")
    result = compare.compare(Path(args.baseline), Path(args.candidate), exp)
    paths = compare.write_tables(result, out, exp.name if exp else "all") if out is not None else []
    print(compare.terminal_table(result.rows))
    tally = ", ".join(f"{n} {v}" for v, n in sorted(result.tally().items()))
    moved = result.moved(args.strict)
    where = f"tables: {paths[0]}, {paths[1]}" if paths else "no tables written (--out DIR writes them)"
    print(f"{result.pairs} runs compared ({tally}): {'MOVED' if moved else 'nothing moved beyond tolerance'}; {where}")
    return 1 if moved else 0


def cmd_view(args: argparse.Namespace) -> int:
    from harness import viewer

    print(viewer.view(Store(args.results), args.target, args.profile, args.seeds, args.no_spawn))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from harness import export
    from harness.results import target_runs

    store = Store(args.results)
    is_run, runs = target_runs(args.target, store, args.profile, args.seeds)
    name = args.target if is_run else load_experiment(args.target).name
    complete = []
    for rid in runs:
        summary, problem = store.verify(rid)
        if summary is not None:
            complete.append(rid)
        elif is_run:
            raise InputError(f"run {rid} cannot be exported: {problem or 'it is not complete'}")
        else:
            print(f"note: {rid}: not exported ({problem or 'not complete'})", file=sys.stderr)
    if not complete:
        raise InputError(f"none of the {len(runs)} runs of {name} in {store.runs} is complete; nothing to export")
    out = Path(args.out) if args.out else Path("exports") / name / args.to
    experiment = export.SINGLE_RUNS if is_run else name
    export.export([store.run_dir(rid) for rid in complete], args.to, out, experiment, runs)
    where = f"TensorBoard event files in {out}" if args.to == "tensorboard" else f"MLflow experiment {experiment} in {out}"
    print(f"exported {len(complete)} run(s) of {name}: {where}; open with: {export.open_command(args.to, out)}")
    return 0


COMMANDS = {
    "list": cmd_list,
    "run": cmd_run,
    "reproduce": cmd_reproduce,
    "report": cmd_report,
    "compare": cmd_compare,
    "view": cmd_view,
    "export": cmd_export,
    "estimate": cli_estimate.cmd_estimate,
}


def _terminate(signum: int, frame: Any) -> None:
    raise Interrupted(signum)


def stopped(signum: int, done: int, left: int) -> str:
    """The one line a stopped command leaves: what was kept, and how to go on."""
    name = signal.Signals(signum).name
    kept = f"{done} run(s) finished in this sweep are kept; " if done or left else "finished runs are kept; "
    rest = f"the {left} not finished resume from their last checkpoint (or start again) when you rerun the same command"
    return f"rrlbench: stopped by {name}: {kept}{rest if left else 'rerun the same command to continue'}"


def main(argv: Sequence[str] | None = None) -> int:
    previous = signal.signal(signal.SIGTERM, _terminate) if threading.current_thread() is threading.main_thread() else None
    try:
        args = build_parser().parse_args(argv)
        return COMMANDS[args.command](args)
    except InputError as exc:
        print(f"rrlbench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(stopped(signal.SIGINT, 0, 0), file=sys.stderr)
        return 128 + signal.SIGINT
    except Interrupted as exc:
        print(stopped(exc.signum, exc.done, exc.left), file=sys.stderr)
        return 128 + exc.signum
    except OSError as exc:  # a full disk, a store made read-only mid-sweep: atomic writes leave nothing half-written
        where = f" ({exc.filename})" if exc.filename else ""
        print(f"rrlbench: error: cannot write to the results folder: {exc.strerror or exc}{where}", file=sys.stderr)
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
