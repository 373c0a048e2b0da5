"""`python -m harness.regress`: rerun the experiments' smoke profiles and compare them with the golden store.

CI's guard that a change has not moved a result (`nox -s regress`): a fresh store is made by the same
`rrlbench reproduce EXPERIMENT --profile smoke` that made `results/golden/`, then `rrlbench compare
--strict` judges it with each experiment's `[tolerances]`. `--regenerate` rebuilds the golden store
instead (its diff is reviewed like code).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from harness import cli
from harness.spec import cell_prefix, load_experiment

GOLDEN = Path("results/golden")
EXPERIMENTS = ("references", "fig11", "fig12")  # fig11's a3c rows are judged with tolerances


def reproduce(experiment: str, root: Path, workers: int) -> int:
    return cli.main(["reproduce", experiment, "--profile", "smoke", "--results", str(root), "--workers", str(workers), "--no-report"])


def forget(golden: Path, experiment: str) -> None:
    """Remove one experiment's runs and tables from the golden store, and nothing of the others'
    (`--regenerate --experiments fig11` rebuilds fig11 alone)."""
    exp = load_experiment(experiment)
    prefixes = tuple(cell_prefix(*cell) for cell in exp.cells())
    runs = golden / "runs"
    for folder in sorted(runs.iterdir()) if runs.is_dir() else ():
        if folder.name.startswith(prefixes):
            shutil.rmtree(folder)
    shutil.rmtree(golden / "tables" / exp.name, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m harness.regress", description=__doc__.splitlines()[0])
    parser.add_argument("--golden", type=Path, default=GOLDEN)
    parser.add_argument("--experiments", nargs="+", default=list(EXPERIMENTS), help="names or experiment files")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--regenerate", action="store_true", help="rebuild the golden store from scratch instead of comparing")
    args = parser.parse_args(argv)
    if args.regenerate:
        for experiment in args.experiments:
            forget(args.golden, experiment)
        return max(reproduce(e, args.golden, args.workers) for e in args.experiments)
    with tempfile.TemporaryDirectory(prefix="rrlbench-regress-") as tmp:
        fresh = Path(tmp) / "fresh"
        worst = 0
        for experiment in args.experiments:
            rc = reproduce(experiment, fresh, args.workers)
            if rc:
                print(f"regress: the {experiment} smoke sweep failed (exit {rc})", file=sys.stderr)
                worst = max(worst, rc)
                continue
            rc = cli.main(["compare", str(args.golden), str(fresh), experiment, "--strict", "--out", str(Path(tmp) / "compare")])
            name = load_experiment(experiment).name
            print(f"regress: {name}: {'unchanged' if rc == 0 else 'MOVED' if rc == 1 else 'bad input'}", file=sys.stderr)
            worst = max(worst, rc)
        return worst


if __name__ == "__main__":
    sys.exit(main())
