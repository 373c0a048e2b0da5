"""Speed ratios: each benchmark records its rate; the session ends with one table of ratios.

Speeds are judged as ratios to the raw simulator measured in the same run, never as absolute times.
"""

from __future__ import annotations

import json
import os

RATES: dict[str, float] = {}  # benchmark name -> units (env steps, or runs for sweeps) per second, median round

# (what, numerator, denominator): a ratio of two rates measured in this session.
RATIOS = [
    ("Fetch env step through the harness / raw mj_step x20", "fetch_harness_step", "fetch_raw_physics"),
    ("Fetch expert rollout (controller + env) / raw mj_step x20", "fetch_expert_rollout", "fetch_raw_physics"),
    ("BC training loop, bc-e2e (update every step) / raw", "bc-e2e_train", "fetch_raw_physics"),
    ("BC training loop, bc-separate approach stage / raw", "bc-separate_train", "fetch_raw_physics"),
    ("Fetch sweep (runs/s), 2 local workers / 1", "sweep_local_2", "sweep_local_1"),
    ("Fetch sweep (runs/s), 2 Ray workers / 1", "sweep_ray_2", "sweep_ray_1"),
    ("Fetch sweep (runs/s), Ray / local, 1 worker", "sweep_ray_1", "sweep_local_1"),
    ("Fetch sweep (runs/s), Ray / local, 2 workers", "sweep_ray_2", "sweep_local_2"),
    ("BC run, default recording / none (median pair, wall time)", "bc_run_recorded_wall", "bc_run_unrecorded_wall"),
    ("BC run, default recording / none (median pair, CPU time)", "bc_run_recorded_cpu", "bc_run_unrecorded_cpu"),
]


def record(benchmark, name: str, units_per_round: int) -> None:
    stats = getattr(benchmark, "stats", None)
    if stats is None:  # --benchmark-disable: the function ran once, untimed
        return
    RATES[name] = units_per_round / stats.stats.median
    benchmark.extra_info["rate_per_s"] = RATES[name]


def pytest_terminal_summary(terminalreporter) -> None:
    rows = [(what, RATES[a], RATES[b], RATES[a] / RATES[b]) for what, a, b in RATIOS if a in RATES and b in RATES]
    if not rows:
        return
    tr = terminalreporter
    tr.section("rrlbench speed ratios (same run)")
    tr.write_line(f"{'what':<62} {'rate/s':>9} {'base/s':>9} {'ratio':>6}")
    for what, num, den, ratio in rows:
        tr.write_line(f"{what:<62} {num:>9.3g} {den:>9.3g} {ratio:>6.2f}")
    if "logger_share_pct" in RATES:
        tr.write_line(f"time inside the recording logger: {RATES['logger_share_pct']:.2f}% of the recorded BC run's wall time")
    if path := os.environ.get("RRLBENCH_RATIOS_JSON"):
        with open(path, "w") as f:
            json.dump([{"what": w, "rate": n, "base_rate": d, "ratio": r} for w, n, d, r in rows], f, indent=2)
