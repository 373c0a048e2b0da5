"""results/BENCH.md's writer (tests/bench/bench_md.py): each benchmark session rewrites only what it measured."""

from __future__ import annotations

from bench.bench_md import SWEEP, bench_md, sections

OLD = """# Speed ratios (`nox -s bench`)

Machine: old.

| what | rate/s | base rate/s | ratio | goal | met |
| --- | ---: | ---: | ---: | --- | --- |
| Fetch env step | 1 | 2 | 0.50 |  |  |

## Where the time goes

Hand-written, with a table of its own:

| what | before | after |
| --- | --- | --- |

## 2026-12-18: a later note

More prose.
"""
TABLE_ROW = ("Fetch env step", 3.0, 4.0, 0.75, "")
SWEEP_ROW = ("fig12 thesis sweep", 500.0, 1000.0, 0.5, ">= 0.67")


def test_a_sweep_session_keeps_the_table_and_every_hand_written_section():
    new = bench_md(OLD, [], [SWEEP_ROW], ["1 run, 10 env steps."], "Machine: new.")
    head, kept = sections(new)
    assert head == sections(OLD)[0]
    assert list(kept) == [SWEEP, "## Where the time goes", "## 2026-12-18: a later note"]
    assert "| fig12 thesis sweep | 500 | 1000 | 0.50 | >= 0.67 | no |" in kept[SWEEP]
    assert "Machine: new." in kept[SWEEP] and "1 run, 10 env steps." in kept[SWEEP]
    assert new.endswith(OLD[OLD.index("## Where the time goes") :])


def test_a_table_session_keeps_the_sweep_section():
    with_sweep = bench_md(OLD, [], [SWEEP_ROW], [], "Machine: sweep.")
    new = bench_md(with_sweep, [TABLE_ROW], [], [], "Machine: table.")
    head, kept = sections(new)
    assert "Machine: table." in head and "| Fetch env step | 3 | 4 | 0.75 |  |  |" in head and "0.50" not in head
    assert kept == sections(with_sweep)[1]


def test_a_session_that_measured_nothing_changes_nothing():
    assert bench_md(OLD, [], [], [], "Machine: new.") == OLD
