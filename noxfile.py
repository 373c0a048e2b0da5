"""Sessions for CI and users: tests, slow, lint, smoke, regress, golden, bench, bench-fig12, report, reproduce-<experiment>.

Every session installs from constraints.txt, the exact versions tested (torch 2.13.0 CPU build).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import nox

nox.options.sessions = ["tests", "lint", "smoke"]
nox.options.reuse_venv = "yes"
PYTHON = "3.11"
# Every built-in experiment (harness/experiments/NAME.toml): smoke runs them all, regress covers them all.
EXPERIMENTS = tuple(sorted(p.stem for p in Path(__file__).parent.joinpath("harness", "experiments").glob("*.toml")))


def install(session: nox.Session) -> None:
    """The project with every extra, pinned; under `nox --no-venv` (CI reuses the tests session's
    environment for the sessions after it) into the interpreter nox runs in."""
    args = ("-c", "constraints.txt", "-e", ".[dev,ray,export]")
    if session.venv_backend == "none":
        session.run("python", "-m", "pip", "install", "--quiet", *args)
    else:
        session.install(*args)


@nox.session(python=PYTHON)
def tests(session: nox.Session) -> None:
    """The whole default test suite (benchmarks excluded: `bench` runs them)."""
    install(session)
    # Two test processes, a file each at a time (module fixtures stay made once): most tests wait on
    # one single-threaded run in a subprocess, so two at a time halve the wall time on 2 cores.
    session.run("pytest", "-n", "2", "--dist", "loadfile", *session.posargs)


@nox.session(python=PYTHON)
def slow(session: nox.Session) -> None:
    """The slow tests the default run leaves out (killed sweeps and workers, Ray, resumes); CI runs them.
    Two at a time, a file each, as `tests` does; then the ones marked `alone` (they time themselves
    against an estimate made for idle cores) one at a time, with the machine to themselves."""
    install(session)
    # Given arguments (say one test file), either pass may select nothing: pytest's "no tests" (5) is then no failure.
    codes = [0, 5] if session.posargs else [0]
    session.run("pytest", "-m", "slow and not bench and not alone", "-n", "2", "--dist", "loadfile", *session.posargs, success_codes=codes)
    session.run("pytest", "-m", "slow and alone and not bench", *session.posargs, success_codes=codes)


@nox.session(python=PYTHON)
def lint(session: nox.Session) -> None:
    """ruff (style, imports, format) and mypy (types, over the whole package: [tool.mypy] in pyproject.toml)."""
    install(session)
    session.run("ruff", "check", ".")
    session.run("ruff", "format", "--check", ".")
    session.run("mypy")


@nox.session(python=PYTHON)
def smoke(session: nox.Session) -> None:
    """Every experiment's smoke profile into a throwaway store: the CLI end to end, in minutes; then
    that store judged against the golden one, as `regress` does (so CI sweeps the smoke runs once)."""
    install(session)
    with tempfile.TemporaryDirectory(prefix="rrlbench-smoke-") as tmp:
        for _pass in ("runs", "skips every finished run"):
            for experiment in EXPERIMENTS:
                session.run("rrlbench", "reproduce", experiment, "--profile", "smoke", "--results", tmp)
        session.run("python", "-m", "harness.regress", "--fresh", tmp)


@nox.session(python=PYTHON)
def bench(session: nox.Session) -> None:
    """Speed as ratios to the raw simulator, measured in the same run (pytest-benchmark JSON in .bench/,
    the table of ratios and goals printed and written to results/BENCH.md)."""
    install(session)
    os.makedirs(".bench", exist_ok=True)
    session.run(
        "pytest", "-m", "bench", "tests/bench", "--benchmark-enable", "--benchmark-json", ".bench/benchmarks.json",
        env={"RRLBENCH_RATIOS_JSON": ".bench/ratios.json", "RRLBENCH_BENCH_MD": "results/BENCH.md"},
    )  # fmt: skip


@nox.session(name="bench-fig12", python=PYTHON)
def bench_fig12(session: nox.Session) -> None:
    """The fig12 sweep's wall time against its physics limit, its own section of results/BENCH.md: `-- [PROFILE]
    [ALGORITHM,...] [SEEDS]` (default: the thesis profile, every algorithm, its seeds; hours on 2 cores, so not in `bench`)."""
    install(session)
    os.makedirs(".bench", exist_ok=True)
    profile, algorithms, seeds = (list(session.posargs) + ["thesis", "", ""][len(session.posargs) :])[:3]
    session.run(
        "pytest", "-m", "bench", "tests/bench/test_fig12_sweep.py", "-s", "--benchmark-enable",
        "--benchmark-json", ".bench/fig12.json",
        env={
            "RRLBENCH_BENCH_FIG12": profile, "RRLBENCH_BENCH_FIG12_ALGORITHMS": algorithms, "RRLBENCH_BENCH_FIG12_SEEDS": seeds,
            "RRLBENCH_RATIOS_JSON": ".bench/fig12-ratios.json", "RRLBENCH_BENCH_MD": "results/BENCH.md",
        },
    )  # fmt: skip


@nox.session(python=PYTHON)
def report(session: nox.Session) -> None:
    """Rebuild every stored experiment's tables, figures and REPORT.md in ./results (or `-- --results DIR`)."""
    install(session)
    session.run("rrlbench", "report", *session.posargs)


@nox.session(python=PYTHON)
def regress(session: nox.Session) -> None:
    """Rerun every experiment's smoke profile into a fresh store and compare with results/golden (fails on any move)."""
    install(session)
    session.run("python", "-m", "harness.regress", *session.posargs)


@nox.session(python=PYTHON)
def golden(session: nox.Session) -> None:
    """Regenerate results/golden from the smoke profiles; review its diff like code."""
    install(session)
    session.run("python", "-m", "harness.regress", "--regenerate", *session.posargs)


for _experiment in EXPERIMENTS:

    @nox.session(name=f"reproduce-{_experiment}", python=PYTHON)
    def reproduce(session: nox.Session, experiment: str = _experiment) -> None:
        """Run an experiment into ./results (profile and workers may follow `--`)."""
        install(session)
        session.run("rrlbench", "reproduce", experiment, *session.posargs)
