"""`python -m harness.regress`: rerun every experiment's smoke profile and compare it with the golden store.

CI's guard that a change has not moved a result (`nox -s regress`): a fresh store is made by the same
sweep that made `results/golden/` (each experiment's `smoke` profile), then `compare` judges it run
by run with the experiment's `[tolerances]`, strictly (a run on one side only, damaged or not finished also counts).
`--regenerate` rebuilds the golden store instead (its diff is reviewed like code); `--fresh DIR` judges
a store the smoke sweeps already made (`nox -s smoke` runs them once through the CLI, then this).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from harness import registry, runner
from harness.atomic import atomic_write_text, read_json
from harness.compare import NOT_JUDGED, compare, terminal_table, write_tables
from harness.errors import InputError
from harness.resolve import resolve
from harness.spec import Experiment, builtin_experiments, load_experiment
from harness.store import REBUILT, Store

GOLDEN = Path("results/golden")
PROFILE = "smoke"


def reproduce(exp: Experiment, root: Path, workers: int) -> int:
    """The experiment's smoke sweep into `root`, with its runs table; 1 if a run failed."""
    reg = registry.load()
    specs = [resolve(s, reg)[0] for s in exp.runs(PROFILE)]
    store = Store(root)
    store.check_writable()
    with store.lock(f"python -m harness.regress ({exp.name})"):
        outcomes = runner.sweep(specs, str(store.root), workers=workers, progress=False)
    atomic_write_text(store.table_dir(exp.name) / "runs.csv", runner.runs_table(outcomes, PROFILE))
    failed = [o for o in outcomes if o.status == "failed"]
    for o in failed:
        print(f"regress: {o.run_id} failed: {o.error}", file=sys.stderr)
    return 1 if failed else 0


def forget(golden: Path, exp: Experiment) -> None:
    """Remove the runs of the experiment's smoke specs from the golden store, matched by cell, seed
    and budget (so a run id changed by a new default goes too), and its tables; the runs of other
    experiments (another budget) stay (`--regenerate --experiments fig11` rebuilds fig11 alone)."""
    wanted = {(s.algorithm, s.env, s.reward, s.seed, s.episodes, s.steps) for s in exp.runs(PROFILE)}
    runs = golden / "runs"
    for folder in sorted(runs.iterdir()) if runs.is_dir() else ():
        doc = read_json(folder / "spec.json")
        spec = doc.get("spec") if isinstance(doc, dict) else None
        if isinstance(spec, dict):
            key = tuple(spec.get(k) for k in ("algorithm", "env", "reward", "seed", "episodes", "steps"))
            if key in wanted:
                shutil.rmtree(folder)
    shutil.rmtree(golden / "tables" / exp.name, ignore_errors=True)


def check(exp: Experiment, golden: Path, fresh: Path, out: Path) -> int:
    """0 when nothing moved against the golden store, 1 when something did (the moved rows printed)."""
    result = compare(golden, fresh, exp)
    write_tables(result, out, exp.name)
    moved = result.moved(strict=True)
    if moved:
        print(terminal_table([r for r in result.rows if r["verdict"] not in ("same", "within tolerance")]))
    bad = sum(r["verdict"] in NOT_JUDGED for r in result.rows)
    also = f"; {bad} run(s) damaged or not finished, not compared (the reason in each row's note)" if bad else ""
    print(f"regress: {exp.name}: {'MOVED' if moved else 'unchanged'} ({result.pairs} runs compared{also})", file=sys.stderr)
    return 1 if moved else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m harness.regress", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--golden", type=Path, default=GOLDEN)
    parser.add_argument(
        "--experiments", nargs="+", default=builtin_experiments(), help="names or experiment files (default: every built-in one)"
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--regenerate", action="store_true", help="rebuild the golden store's runs of these experiments instead of comparing"
    )
    parser.add_argument(
        "--fresh",
        type=Path,
        help="compare the runs already in this store (made by the same smoke sweeps, e.g. `nox -s smoke`'s) instead of rerunning them",
    )
    args = parser.parse_args(argv)
    try:
        experiments = [load_experiment(e) for e in args.experiments]
        if args.regenerate:
            for exp in experiments:
                forget(args.golden, exp)
            worst = max(reproduce(exp, args.golden, args.workers) for exp in experiments)
            shutil.rmtree(args.golden / REBUILT, ignore_errors=True)  # retrained copies of runs kept without checkpoints
            return worst
        if args.fresh is not None and not (args.fresh / "runs").is_dir():
            raise InputError(f"--fresh {args.fresh} holds no runs/ folder: it is not a results store")
        with tempfile.TemporaryDirectory(prefix="rrlbench-regress-") as tmp:
            fresh = args.fresh or Path(tmp) / "fresh"
            worst = 0
            for exp in experiments:
                rc = 0 if args.fresh else reproduce(exp, fresh, args.workers)
                if rc:
                    print(f"regress: the {exp.name} smoke sweep failed", file=sys.stderr)
                    worst = max(worst, rc)
                    continue
                worst = max(worst, check(exp, args.golden, fresh, Path(tmp) / "compare"))
            return worst
    except InputError as exc:
        print(f"regress: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
