"""The fig12 sweep's wall time against its physics limit: `rrlbench reproduce fig12 --profile P --workers 2` into a
fresh store, as a user runs it (the CLI's start and the pool's included), against the time 2 cores would take to step
the sweep's env steps, training and evaluation (tests/bench/sweep_steps.py, read from the store), at the raw physics
rate (conftest's raw pass: `mj_step(model, data, nstep=20)` per env step, 7 passes just before the sweep and 7 just
after it, their median).

The row is a rate like the others: env steps/s of the sweep over 2 x the raw rate, so a wall time of at most 1.5x
the limit is a ratio of at least 1 / 1.5 = 0.67.

Opt-in, as the thesis profile takes hours here (the BC cells ~4 h on 2 cores, DDPG+HER ~3 h a seed more):
`nox -s bench-fig12 -- [PROFILE] [ALGORITHM,...] [SEEDS]` sets RRLBENCH_BENCH_FIG12 (the profile),
RRLBENCH_BENCH_FIG12_ALGORITHMS (a subset of fig12's algorithms, run with `--only`; all of them when empty) and
RRLBENCH_BENCH_FIG12_SEEDS (`--seeds`; the profile's when empty).
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time

import pytest

from .conftest import RATES, RAW_STEPS, SWEEP_LINES, SWEEP_RATIOS
from .sweep_steps import per_algorithm

pytestmark = pytest.mark.bench
PROFILE = os.environ.get("RRLBENCH_BENCH_FIG12", "")
ALGORITHMS = [a for a in os.environ.get("RRLBENCH_BENCH_FIG12_ALGORITHMS", "").split(",") if a]
SEEDS = os.environ.get("RRLBENCH_BENCH_FIG12_SEEDS", "")  # the profile's own when empty
WORKERS = 2
RAW_PASSES = 7


def sweep_label(profile: str, algorithms: list[str], seeds: str) -> str:
    which = ", ".join(algorithms) if algorithms else "every algorithm"
    seeds = f"{seeds} seed(s)" if seeds else "its seeds"
    return f"fig12 {profile} sweep ({which}; {seeds}), {WORKERS} local workers: env steps/s / ({WORKERS} x raw) (1/x = wall / limit)"


if PROFILE:
    SWEEP_RATIOS.append((sweep_label(PROFILE, ALGORITHMS, SEEDS), "fig12_sweep", "fig12_limit", ">= 0.67"))


@pytest.mark.skipif(not PROFILE, reason="opt-in (hours at the thesis profile): nox -s bench-fig12 -- [PROFILE] [ALGORITHMS] [SEEDS]")
def test_fig12_sweep_against_its_physics_limit(benchmark, tmp_path, raw_physics):
    def raw_rate() -> list[float]:
        rates = []
        for _ in range(RAW_PASSES):
            start = time.perf_counter()
            raw_physics()
            rates.append(RAW_STEPS / (time.perf_counter() - start))
        return rates

    store = tmp_path / "store"
    command = [sys.executable, "-m", "harness.cli", "reproduce", "fig12", "--profile", PROFILE, *[f"--only={a}" for a in ALGORITHMS]]
    command += ["--workers", str(WORKERS), "--results", str(store), "--no-report", *(["--seeds", SEEDS] if SEEDS else [])]

    def sweep() -> None:
        out = subprocess.run(command, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr

    before = raw_rate()
    benchmark.pedantic(sweep, rounds=1, iterations=1)
    after = raw_rate()
    by_algorithm = per_algorithm(store)
    steps = sum(played for _, played, _ in by_algorithm.values())
    stats = getattr(benchmark, "stats", None)
    if stats is None:  # --benchmark-disable
        return
    wall = stats.stats.median
    raw = statistics.median(before + after)
    RATES["fig12_sweep"], RATES["fig12_limit"] = steps / wall, WORKERS * raw
    limit = steps / (WORKERS * raw)
    benchmark.extra_info.update(
        env_steps=steps, wall_s=wall, limit_s=limit, wall_over_limit=wall / limit, raw_before=before, raw_after=after
    )
    SWEEP_LINES.append(
        f"{sum(n for n, _, _ in by_algorithm.values())} runs, {steps:,} env steps (training and evaluation) in {wall:,.0f} s of wall time; "
        f"the physics limit {limit:,.0f} s ({WORKERS} x {raw:,.0f} raw env steps/s, the median of {RAW_PASSES} raw passes before the "
        f"sweep, {statistics.median(before):,.0f}/s, and {RAW_PASSES} after, {statistics.median(after):,.0f}/s): "
        f"wall / limit = {wall / limit:.2f} (goal <= 1.5). Per algorithm, its runs' own wall time (summed) against raw physics:"
    )
    for algorithm, (n, played, run_wall) in by_algorithm.items():
        SWEEP_LINES.append(f"- {algorithm}: {n} runs, {played:,} env steps in {run_wall:,.0f} s, {played / run_wall / raw:.2f} of raw")
