"""Speed ratios: each benchmark records its rate; the session ends with one table of ratios.

Speeds are judged as ratios to the raw simulator measured in the same run, never as absolute times.
The machines this runs on change speed in phases (a raw-physics round took 0.42 s, then 0.74 s, in
one run on the AMD EPYC, 2026-12-18), so a benchmark may pair each of its rounds with a raw pass run
just before it (`BaseBeforeEachRound`, pytest-benchmark's untimed `setup`); its ratio is then the
median of the per-round ratios, and both sides of each see the same phase. A row between two
benchmarks paired with the same base divides their paired ratios, so that each is judged against
its own phase (the Mario rows: each training round against an emulator pass of its own).
"""

from __future__ import annotations

import json
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from .bench_md import Row, bench_md, goal_met, machine_line

RATES: dict[str, float] = {}  # benchmark name -> units (env steps, or runs for sweeps) per second, median round
PAIRED: dict[tuple[str, str], tuple[float, float]] = {}  # (benchmark, its base) -> (median per-round ratio, median base rate)

# (what, numerator, denominator, goal): a ratio of two rates measured in this session, and the goal
# the speed issue set for it ("" where none was set).
RATIOS = [
    ("Fetch env step through the harness / raw mj_step x20", "fetch_harness_step", "fetch_raw_physics", ""),
    ("Fetch expert rollout (controller + env) / raw mj_step x20", "fetch_expert_rollout", "fetch_raw_physics", ">= 0.85"),
    ("BC training loop, bc-e2e (update every step) / raw", "bc-e2e_train", "fetch_raw_physics", ">= 0.6"),
    ("BC training loop, bc-separate approach stage / raw", "bc-separate_train", "fetch_raw_physics", ">= 0.6"),
    # issue 22 set no goal: the HER paper's schedule (40 updates of 256 per 2 episodes) is mostly network updates
    ("ddpg-her training loop (DDPG + HER as baselines, 40 updates per 2 episodes) / raw", "ddpg-her_train", "fetch_raw_physics", ""),
    ("Fetch sweep (runs/s), 2 local workers / 1", "sweep_local_2", "sweep_local_1", ">= 1.8"),
    ("Fetch sweep (runs/s), 2 Ray workers / 1", "sweep_ray_2", "sweep_ray_1", ""),
    # against a Ray instance started afresh for each sweep, whose start and stop (a few seconds) weigh heavily
    # beside 6 runs of ~6 s: no goal (issue 39 moved the Ray goal to the running cluster's row below)
    ("Fetch sweep (runs/s), Ray / local, 1 worker", "sweep_ray_1", "sweep_local_1", ""),
    ("Fetch sweep (runs/s), Ray / local, 2 workers", "sweep_ray_2", "sweep_local_2", ""),
    # issue 39's goal: the harness's Ray path on a cluster already running (--address), runs of ~1 min
    (
        "Fetch sweep of ~1 min runs (runs/s), Ray on a running loopback cluster (2 CPUs, --address) / local, 2 workers",
        "sweep_ray_cluster_2",
        "sweep_long_local_2",
        ">= 0.95",
    ),
    # recorded / unrecorded throughput >= 0.95 is a recording cost of at most 5% of run time
    ("BC run, default recording / none (median pair, wall time)", "bc_run_recorded_wall", "bc_run_unrecorded_wall", ">= 0.95"),
    ("BC run, default recording / none (median pair, CPU time)", "bc_run_recorded_cpu", "bc_run_unrecorded_cpu", ">= 0.95"),
]


TRACE_EPISODES = 10
RAW_STEPS = TRACE_EPISODES * 50  # env steps in one raw-physics pass over the trace (50-step episodes)


@pytest.fixture(scope="session")
def fetch_env():
    from harness.envs import fetch

    e = fetch.make_env("sparse")
    yield e
    e.close()


@pytest.fixture(scope="session")
def trace(fetch_env):
    """Per episode of the expert: its seed, the physics state before each step and the action taken."""
    import mujoco
    import numpy as np

    from harness.envs import fetch
    from harness.plugin import eval_seed

    model, data = fetch_env.unwrapped.model, fetch_env.unwrapped.data
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    episodes = []
    for i in range(TRACE_EPISODES):
        obs, _ = fetch_env.reset(seed=eval_seed(0, i))
        controller = fetch.expert()
        controller.reset(obs)
        states, actions = [], []
        for _ in range(fetch.EPISODE_STEPS):
            state = np.empty(mujoco.mj_stateSize(model, spec))
            mujoco.mj_getState(model, data, state, spec)
            action = controller.act(obs)
            obs, *_ = fetch_env.step(action)
            states.append(state)
            actions.append(action)
        episodes.append((eval_seed(0, i), states, actions))
    assert sum(len(s) for _, s, _ in episodes) == RAW_STEPS
    return episodes


@pytest.fixture(scope="session")
def raw_physics(fetch_env, trace) -> Callable[[], None]:
    """One raw pass: every traced state set, then `mj_step(model, data, nstep=20)` (one env step) alone."""
    import mujoco

    model, data = fetch_env.unwrapped.model, fetch_env.unwrapped.data
    spec = mujoco.mjtState.mjSTATE_INTEGRATION

    def physics() -> None:
        for _, states, _ in trace:
            for state in states:
                mujoco.mj_setState(model, data, state, spec)
                mujoco.mj_step(model, data, nstep=20)  # one env step: 20 substeps of 2 ms

    return physics


class BaseBeforeEachRound:
    """A pytest-benchmark `setup` (untimed): runs `base`, `units` of work, and keeps its time;
    `name` is the benchmark of the same work on its own (the ratio's denominator in RATIOS)."""

    def __init__(self, base: Callable[[], None], units: int, name: str = "fetch_raw_physics") -> None:
        self.base, self.units, self.name, self.times = base, units, name, []

    def __call__(self) -> None:
        start = time.perf_counter()
        self.base()
        self.times.append(time.perf_counter() - start)


def record(benchmark, name: str, units_per_round: int, paired: BaseBeforeEachRound | None = None) -> None:
    stats = getattr(benchmark, "stats", None)
    if stats is None:  # --benchmark-disable: the function ran once, untimed
        return
    RATES[name] = units_per_round / stats.stats.median
    benchmark.extra_info["rate_per_s"] = RATES[name]
    if paired is not None:  # setup also ran before each warm-up round: the last len(rounds) are the timed rounds'
        rounds = stats.stats.data
        base_rates = [paired.units / t for t in paired.times[-len(rounds) :]]
        ratios = [units_per_round / t / b for t, b in zip(rounds, base_rates, strict=True)]
        PAIRED[name, paired.name] = (statistics.median(ratios), statistics.median(base_rates))
        benchmark.extra_info["paired_ratios"] = ratios


def _row(what: str, a: str, b: str, goal: str) -> Row:
    if (a, b) in PAIRED:  # each round against the base pass just before it
        ratio, base = PAIRED[a, b]
        return what, RATES[a], base, ratio, goal
    if shared := [base for x, base in PAIRED if x == a and (b, base) in PAIRED]:  # both paired with one base
        return what, RATES[a], RATES[b], PAIRED[a, shared[0]][0] / PAIRED[b, shared[0]][0], goal
    return what, RATES[a], RATES[b], RATES[a] / RATES[b], goal


# Rows with a section of their own in BENCH.md, measured by an opt-in session at another time than the table
# (`nox -s bench-fig12`: hours), and the lines that section says beside its table.
SWEEP_RATIOS: list[tuple[str, str, str, str]] = []
SWEEP_LINES: list[str] = []


def _rows(ratios: list[tuple[str, str, str, str]]) -> list[Row]:
    return [_row(*r) for r in ratios if r[1] in RATES and (r[2] in RATES or (r[1], r[2]) in PAIRED)]


def pytest_terminal_summary(terminalreporter) -> None:
    rows, sweep_rows = _rows(RATIOS), _rows(SWEEP_RATIOS)
    if not rows and not sweep_rows:
        return
    tr = terminalreporter
    tr.section("rrlbench speed ratios (same run)")
    tr.write_line(f"{'what':<70} {'rate/s':>9} {'base/s':>9} {'ratio':>6} {'goal':>7} {'met':>4}")
    for what, num, den, ratio, goal in rows + sweep_rows:
        tr.write_line(f"{what:<70} {num:>9.3g} {den:>9.3g} {ratio:>6.2f} {goal:>7} {goal_met(ratio, goal):>4}")
    if "logger_share_pct" in RATES:
        tr.write_line(f"time inside the recording logger: {RATES['logger_share_pct']:.2f}% of the recorded BC run's wall time")
    for line in SWEEP_LINES:
        tr.write_line(line)
    if path := os.environ.get("RRLBENCH_RATIOS_JSON"):
        records = [
            {"what": w, "rate": n, "base_rate": d, "ratio": r, "goal": g, "met": goal_met(r, g)} for w, n, d, r, g in rows + sweep_rows
        ]
        with open(path, "w") as f:
            json.dump(records, f, indent=2)
    if path := os.environ.get("RRLBENCH_BENCH_MD"):
        old = Path(path).read_text() if os.path.exists(path) else ""
        Path(path).write_text(bench_md(old, rows, sweep_rows, SWEEP_LINES, machine_line()))
