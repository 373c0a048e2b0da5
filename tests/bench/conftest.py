"""Speed ratios: each benchmark records its rate; the session ends with one table of ratios.

Speeds are judged as ratios to the raw simulator measured in the same run, never as absolute times.
"""

from __future__ import annotations

import json
import os

RATES: dict[str, float] = {}  # benchmark name -> env steps per second (median round)

# (what, numerator, denominator): a ratio of two rates measured in this session.
RATIOS = [
    ("Fetch env step through the harness / raw mj_step x20", "fetch_harness_step", "fetch_raw_physics"),
    ("Fetch expert rollout (controller + env) / raw mj_step x20", "fetch_expert_rollout", "fetch_raw_physics"),
    ("BC training loop, bc-e2e (update every step) / raw", "bc-e2e_train", "fetch_raw_physics"),
    ("BC training loop, bc-separate approach stage / raw", "bc-separate_train", "fetch_raw_physics"),
]


def record(benchmark, name: str, steps_per_round: int) -> None:
    stats = getattr(benchmark, "stats", None)
    if stats is None:  # --benchmark-disable: the function ran once, untimed
        return
    RATES[name] = steps_per_round / stats.stats.median
    benchmark.extra_info["steps_per_s"] = RATES[name]


def pytest_terminal_summary(terminalreporter) -> None:
    rows = [(what, RATES[a], RATES[b], RATES[a] / RATES[b]) for what, a, b in RATIOS if a in RATES and b in RATES]
    if not rows:
        return
    tr = terminalreporter
    tr.section("rrlbench speed ratios (same run)")
    tr.write_line(f"{'what':<62} {'steps/s':>9} {'raw/s':>9} {'ratio':>6}")
    for what, num, den, ratio in rows:
        tr.write_line(f"{what:<62} {num:>9.0f} {den:>9.0f} {ratio:>6.2f}")
    if path := os.environ.get("RRLBENCH_RATIOS_JSON"):
        with open(path, "w") as f:
            json.dump([{"what": w, "rate": n, "raw_rate": d, "ratio": r} for w, n, d, r in rows], f, indent=2)
