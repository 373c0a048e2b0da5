"""Speed ratios: each benchmark records its rate; the session ends with one table of ratios.

Speeds are judged as ratios to the raw simulator measured in the same run, never as absolute times.
"""

from __future__ import annotations

import json
import os
import time

RATES: dict[str, float] = {}  # benchmark name -> units (env steps, or runs for sweeps) per second, median round

# (what, numerator, denominator, goal): a ratio of two rates measured in this session, and the goal
# the speed issue set for it ("" where none was set).
RATIOS = [
    ("Fetch env step through the harness / raw mj_step x20", "fetch_harness_step", "fetch_raw_physics", ""),
    ("Fetch expert rollout (controller + env) / raw mj_step x20", "fetch_expert_rollout", "fetch_raw_physics", ">= 0.85"),
    ("BC training loop, bc-e2e (update every step) / raw", "bc-e2e_train", "fetch_raw_physics", ">= 0.6"),
    ("BC training loop, bc-separate approach stage / raw", "bc-separate_train", "fetch_raw_physics", ">= 0.6"),
    # issue 22 set no goal: the HER paper's schedule (40 updates of 256 per 2 episodes) is mostly network updates
    ("ddpg-her training loop (SB3 DDPG + HER, 40 updates per 2 episodes) / raw", "ddpg-her_train", "fetch_raw_physics", ""),
    ("Fetch sweep (runs/s), 2 local workers / 1", "sweep_local_2", "sweep_local_1", ">= 1.8"),
    ("Fetch sweep (runs/s), 2 Ray workers / 1", "sweep_ray_2", "sweep_ray_1", ""),
    ("Fetch sweep (runs/s), Ray / local, 1 worker", "sweep_ray_1", "sweep_local_1", ""),
    ("Fetch sweep (runs/s), Ray / local, 2 workers", "sweep_ray_2", "sweep_local_2", ""),
    # recorded / unrecorded throughput >= 0.95 is a recording cost of at most 5% of run time
    ("BC run, default recording / none (median pair, wall time)", "bc_run_recorded_wall", "bc_run_unrecorded_wall", ">= 0.95"),
    ("BC run, default recording / none (median pair, CPU time)", "bc_run_recorded_cpu", "bc_run_unrecorded_cpu", ">= 0.95"),
]


def record(benchmark, name: str, units_per_round: int) -> None:
    stats = getattr(benchmark, "stats", None)
    if stats is None:  # --benchmark-disable: the function ran once, untimed
        return
    RATES[name] = units_per_round / stats.stats.median
    benchmark.extra_info["rate_per_s"] = RATES[name]


def _goal_met(ratio: float, goal: str) -> str:
    if not goal:
        return ""
    op, value = goal.split()
    return "yes" if (ratio >= float(value) if op == ">=" else ratio <= float(value)) else "no"


def pytest_terminal_summary(terminalreporter) -> None:
    rows = [(what, RATES[a], RATES[b], RATES[a] / RATES[b], goal) for what, a, b, goal in RATIOS if a in RATES and b in RATES]
    if not rows:
        return
    tr = terminalreporter
    tr.section("rrlbench speed ratios (same run)")
    tr.write_line(f"{'what':<70} {'rate/s':>9} {'base/s':>9} {'ratio':>6} {'goal':>7} {'met':>4}")
    for what, num, den, ratio, goal in rows:
        tr.write_line(f"{what:<70} {num:>9.3g} {den:>9.3g} {ratio:>6.2f} {goal:>7} {_goal_met(ratio, goal):>4}")
    if "logger_share_pct" in RATES:
        tr.write_line(f"time inside the recording logger: {RATES['logger_share_pct']:.2f}% of the recorded BC run's wall time")
    if path := os.environ.get("RRLBENCH_RATIOS_JSON"):
        records = [{"what": w, "rate": n, "base_rate": d, "ratio": r, "goal": g, "met": _goal_met(r, g)} for w, n, d, r, g in rows]
        with open(path, "w") as f:
            json.dump(records, f, indent=2)
    if path := os.environ.get("RRLBENCH_BENCH_MD"):
        _write_bench_md(path, rows)


PROFILES = "## Where the time goes"


def _write_bench_md(path: str, rows: list[tuple[str, float, float, float, str]]) -> None:
    """results/BENCH.md: the latest table, with the machine it came from."""
    from harness.provenance import provenance

    prov = provenance()
    lines = [
        "# Speed ratios (`nox -s bench`)",
        "",
        f"Machine: {prov['cpu']}, {prov['cpu_count']} cores, {prov['platform']}; Python {prov['python']}, "
        f"torch {prov['packages'].get('torch')}, mujoco {prov['packages'].get('mujoco')}; commit {str(prov['git_commit'])[:12]}"
        f"{' (dirty)' if prov['git_dirty'] else ''}; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "",
        "Each ratio divides two rates measured in the same pytest-benchmark session (median round).",
        "",
        "| what | rate/s | base rate/s | ratio | goal | met |",
        "| --- | ---: | ---: | ---: | --- | --- |",
        *(f"| {w} | {n:.4g} | {d:.4g} | {r:.2f} | {g} | {_goal_met(r, g)} |" for w, n, d, r, g in rows),
        "",
    ]
    kept = ""  # the hand-written profiles after the table: what the numbers mean stays with them
    if os.path.exists(path):
        with open(path) as f:
            old = f.read()
        if PROFILES in old:
            kept = old[old.index(PROFILES) :]
    with open(path, "w") as f:
        f.write("\n".join(lines) + ("\n" + kept if kept else ""))
