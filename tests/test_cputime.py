"""A run's CPU time (harness/cputime.py): its own process's and its waited-for workers', carried across a
resume, and the time on idle cores of its own that `rrlbench estimate` reads from it."""

import multiprocessing as mp
import time

import pytest

from harness.cputime import CpuClock, busy_s


def spin(seconds: float) -> None:
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass


def test_the_clock_counts_this_process_and_the_workers_it_waited_for():
    clock = CpuClock()
    spin(0.2)
    workers = [mp.get_context("spawn").Process(target=spin, args=(0.3,)) for _ in range(2)]
    for w in workers:
        w.start()
    assert clock.spent()[1] == pytest.approx(0.0, abs=0.02)  # running workers are not counted yet
    for w in workers:
        w.join()
    own, theirs = clock.spent()
    assert 0.2 <= own < 1.5  # its own spin, and starting two processes
    assert theirs >= 0.6  # both workers' spins (and their start)


def test_a_resumed_clock_starts_at_its_checkpoints_seconds():
    clock = CpuClock((5.0, 7.0))
    spin(0.05)
    own, theirs = clock.spent()
    assert own >= 5.05 and theirs >= 7.0


def test_busy_time_is_the_longer_of_the_run_process_and_one_worker():
    assert busy_s((7.0, 60.0), workers=2) == 30.0  # two workers training beside an evaluating process
    assert busy_s((40.0, 60.0), workers=2) == 40.0
    assert busy_s((12.5, 0.0), workers=1) == 12.5  # one process
    assert busy_s((1.0, 3.0), workers=0) == 3.0  # no workers declared: counted as one
