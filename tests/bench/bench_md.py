"""results/BENCH.md: the table `nox -s bench` measured, the fig12 sweep's section `nox -s bench-fig12` measured (each
rewritten only by the session that measured its rows), and the hand-written sections after them, kept as they are."""

from __future__ import annotations

import re
import time

Row = tuple[str, float, float, float, str]  # (what, rate/s, base rate/s, ratio, goal)


def goal_met(ratio: float, goal: str) -> str:
    if not goal:
        return ""
    op, value = goal.split()
    return "yes" if (ratio >= float(value) if op == ">=" else ratio <= float(value)) else "no"


SWEEP = "## The fig12 sweep against its physics limit"  # its own section, before the hand-written ones


def machine_line() -> str:
    from harness.provenance import provenance

    prov = provenance()
    return (
        f"Machine: {prov['cpu']}, {prov['cpu_count']} cores, {prov['platform']}; Python {prov['python']}, "
        f"torch {prov['packages'].get('torch')}, mujoco {prov['packages'].get('mujoco')}; commit {str(prov['git_commit'])[:12]}"
        f"{' (dirty)' if prov['git_dirty'] else ''}; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}."
    )


def _table(rows: list[Row]) -> list[str]:
    return [
        "| what | rate/s | base rate/s | ratio | goal | met |",
        "| --- | ---: | ---: | ---: | --- | --- |",
        *(f"| {w} | {n:.4g} | {d:.4g} | {r:.2f} | {g} | {goal_met(r, g)} |" for w, n, d, r, g in rows),
    ]


def sections(text: str) -> tuple[str, dict[str, str]]:
    """BENCH.md as (the part before its first `## ` header, {header: the section under it, header included})."""
    parts = re.split(r"(?m)^(?=## )", text)
    head, rest = (parts[0], parts[1:]) if parts and not parts[0].startswith("## ") else ("", parts)
    return head, {part.splitlines()[0]: part for part in rest}


def bench_md(old: str, rows: list[Row], sweep_rows: list[Row], sweep_lines: list[str], machine: str) -> str:
    """results/BENCH.md: the table of this session's rows (or the old one, when it measured none of them), the
    fig12 sweep's section likewise, then every hand-written section of the old file as it was (what the
    numbers mean stays with them)."""
    head, kept = sections(old)
    if rows:
        head = "\n".join(
            [
                "# Speed ratios (`nox -s bench`)",
                "",
                machine,
                "",
                "Each ratio divides two rates measured in the same pytest-benchmark session. The Fetch env, rollout and BC rows",
                "(against a raw-physics pass), the 2-local-worker sweep (against a 1-worker sweep) and the Mario training rows",
                "(against a raw-emulator pass) are the median over rounds of each round against its base run just before it, the",
                "base rate the median of those; Mario 2 workers / 1 and A3C+ICM / A3C divide the two sides' such ratios (each",
                "side against its own emulator passes); the others divide two benchmarks' median rounds.",
                "",
                *_table(rows),
                "",
                "",
            ]
        )
    if sweep_rows:
        body = [SWEEP, "", f"`nox -s bench-fig12` (opt-in: hours at the thesis profile). {machine}", "", *_table(sweep_rows), ""]
        kept[SWEEP] = "\n".join([*body, *sweep_lines, "", ""] if sweep_lines else [*body, ""])
    order = [SWEEP] if SWEEP in kept else []
    order += [h for h in kept if h != SWEEP]
    return head + "".join(kept[h] for h in order)
