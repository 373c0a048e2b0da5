"""The speed table's rows (tests/bench/conftest.py): which rates a ratio divides."""

from __future__ import annotations

from bench import conftest as bench


def test_two_benchmarks_paired_with_one_base_divide_their_per_round_ratios(monkeypatch):
    # a ran at 10/s while the base ran at 20/s; b at 20/s while the base ran at 80/s: per phase, a is twice b
    monkeypatch.setattr(bench, "RATES", {"a": 10.0, "b": 20.0, "raw": 50.0})
    monkeypatch.setattr(bench, "PAIRED", {("a", "raw"): (0.5, 20.0), ("b", "raw"): (0.25, 80.0)})
    assert bench._row("a / b", "a", "b", ">= 1.8") == ("a / b", 10.0, 20.0, 2.0, ">= 1.8")
    assert bench._row("a / raw", "a", "raw", "") == ("a / raw", 10.0, 20.0, 0.5, "")


def test_unpaired_benchmarks_divide_their_median_rates(monkeypatch):
    monkeypatch.setattr(bench, "RATES", {"a": 10.0, "b": 20.0, "raw": 50.0})
    monkeypatch.setattr(bench, "PAIRED", {("a", "raw"): (0.5, 20.0)})
    assert bench._row("a / b", "a", "b", "") == ("a / b", 10.0, 20.0, 0.5, "")
