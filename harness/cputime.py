"""A run's CPU time: the measure of its pace that other work on the machine does not inflate.

A run's wall clock (`wall_s`) grows when other processes share its cores; the CPU time of its own
processes hardly does. `CpuClock` counts, from the start of the run's training, the CPU seconds of
this process and of the worker processes it has ended and waited for (Hogwild workers are joined when
training ends), carried across a resume like the wall clock. `busy_s` turns the two into the run's
time on idle cores that it reserved for itself: the longer of this process's own CPU time and one
worker's mean. summary.json keeps it as `busy_s`, which `rrlbench estimate` reads (harness/estimate.py).
A worker counts once waited for, so a Hogwild run resumed after a crash misses its workers' seconds
before the crash (they were never waited for): its `busy_s` is short by that much.
"""

from __future__ import annotations

import resource


def _cpu_now() -> tuple[float, float]:
    """(this process's, its waited-for children's) user + system CPU seconds so far."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


class CpuClock:
    def __init__(self, carried: tuple[float, float] = (0.0, 0.0)) -> None:
        """A clock from now, or (resuming) one that starts at the `carried` (own, workers') seconds of a checkpoint."""
        self.carried = (float(carried[0]), float(carried[1]))
        self.start = _cpu_now()

    def spent(self) -> tuple[float, float]:
        """(this process's, its ended workers') CPU seconds in the run so far."""
        own, children = _cpu_now()
        return (
            round(self.carried[0] + own - self.start[0], 3),
            round(self.carried[1] + children - self.start[1], 3),
        )


def busy_s(spent: tuple[float, float], workers: int) -> float:
    """The run's time on idle cores of its own: this process's CPU seconds or one of its `workers`'
    (the processes that run in parallel beside it; 1 for a run without any), whichever is longer."""
    own, children = spent
    return round(max(own, children / max(1, workers)), 3)
