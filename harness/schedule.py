"""The sweep's scheduling, simulated: how long a sweep of runs of known durations takes on given nodes.

Pure: no run, no store. It packs runs as the local pool and Ray do (harness/resources.py says what each
run reserves): on a node, runs go at once while the CPUs (and GPUs) they reserve fit the node's; a run
starts as soon as a node has room for it, taking the queued runs in spec order and letting a later,
smaller run start where an earlier one does not fit yet (greedy list scheduling). On a cluster (Ray) a
run that reserves more than every node has is refused; on this machine (the local pool) it runs
alone, on a node otherwise idle.
"""

from __future__ import annotations

import heapq
import re
from collections.abc import Sequence
from dataclasses import dataclass

from harness.errors import InputError

MAX_NODES, MAX_CPUS, MAX_GPUS = 100_000, 4096, 64  # per --cluster: beyond these it is a typo, not a machine


@dataclass(frozen=True)
class Cluster:
    """`nodes` alike machines of `cpus` CPUs and `gpus` GPUs each; `local`: the local pool on one machine
    (a run bigger than it runs alone) rather than Ray (a run bigger than every node is refused)."""

    nodes: int
    cpus: int
    gpus: int = 0
    local: bool = False

    def __str__(self) -> str:
        gpus = f", {self.gpus} GPU{'s' if self.gpus != 1 else ''} each" if self.gpus else ""
        kind = "the local pool" if self.local else "Ray"
        return f"{self.nodes} x {self.cpus} CPUs{gpus} ({kind})"


_CLUSTER = re.compile(r"^\s*(\d+)\s*[xX*]\s*(\d+)\s*(?:,\s*(\d+)\s*)?$")


def parse_cluster(text: str, local: bool | None = None) -> Cluster:
    """`NODESxCPUS[,GPUS]` (`4x16`, `1x16,1`: GPUs per node) as a Cluster; `local` None: the local pool
    for one node, Ray for more. One sentence for anything else."""
    match = _CLUSTER.match(text)
    if match is None:
        raise InputError(f"--cluster expects NODESxCPUS or NODESxCPUS,GPUS (e.g. 4x16 or 1x16,1), got {text!r}")
    nodes, cpus, gpus = int(match[1]), int(match[2]), int(match[3] or 0)
    if not 1 <= nodes <= MAX_NODES or not 1 <= cpus <= MAX_CPUS or not 0 <= gpus <= MAX_GPUS:
        raise InputError(
            f"--cluster {text!r}: nodes must lie in 1..{MAX_NODES}, CPUs per node in 1..{MAX_CPUS} and GPUs per node in 0..{MAX_GPUS}"
        )
    local = nodes == 1 if local is None else local
    if local and nodes > 1:
        raise InputError(f"--cluster {text!r} has {nodes} nodes: the local pool runs on one machine (use --executor ray)")
    return Cluster(nodes, cpus, gpus, local)


@dataclass(frozen=True)
class Job:
    """A run to place: what it reserves and how long it takes."""

    name: str
    cpus: int
    seconds: float
    gpus: float = 0.0


def check_fits(jobs: list[Job], cluster: Cluster) -> None:
    """One sentence for a run that no node of a cluster (Ray) can take; on the local pool every run fits (alone)."""
    if cluster.local:
        return
    for job in jobs:
        refuse_unplaceable(f"a run of {job.name}", job.cpus, job.gpus, [(cluster.cpus, cluster.gpus)] * cluster.nodes)


def refuse_unplaceable(name: str, cpus: float, gpus: float, nodes: Sequence[tuple[float, float]]) -> None:
    """The one sentence, for the estimate and for a Ray sweep before any run starts, when no node of
    `nodes` ((CPUs, GPUs) each) can take the run `name` that reserves `cpus` CPUs and `gpus` GPUs."""
    most_cpus = max((c for c, _ in nodes), default=0.0)
    most_gpus = max((g for _, g in nodes), default=0.0)
    if cpus > most_cpus:
        why = f"more than any node of the cluster has (the largest: {most_cpus:g})"
        raise InputError(f"{name} reserves {cpus:g} CPUs (its plugin's `resources`), {why}; use larger nodes or fewer workers")
    if gpus > most_gpus:
        has = f"the largest node has {most_gpus:g}" if most_gpus else "no node has one"
        raise InputError(f"{name} reserves {gpus:g} GPU under --device cuda, but {has}; use --device cpu or a GPU node")
    if not any(cpus <= c and gpus <= g for c, g in nodes):
        raise InputError(f"{name} reserves {cpus:g} CPUs and {gpus:g} GPU under --device cuda, but no node has both")


def simulate(jobs: list[Job], cluster: Cluster) -> float:
    """The wall clock of running `jobs` (in order) on `cluster`, from the first start to the last end."""
    check_fits(jobs, cluster)
    free_cpus = [cluster.cpus] * cluster.nodes
    free_gpus = [float(cluster.gpus)] * cluster.nodes
    running: list[tuple[float, int, int, int, float]] = []  # (end, order, node, cpus, gpus), a heap
    queue = list(enumerate(jobs))
    now = 0.0
    while queue or running:
        waiting = []
        for order, job in queue:
            node = _place(job, free_cpus, free_gpus, cluster)
            if node is None:
                waiting.append((order, job))
                continue
            cpus = min(job.cpus, cluster.cpus)  # a run bigger than the local pool takes all of it
            gpus = min(job.gpus, cluster.gpus)
            free_cpus[node] -= cpus
            free_gpus[node] -= gpus
            heapq.heappush(running, (now + job.seconds, order, node, cpus, gpus))
        queue = waiting
        if not running:  # nothing fits an idle cluster: check_fits refuses that before
            raise AssertionError("a run fits no idle node")
        now, _, node, cpus, gpus = heapq.heappop(running)
        free_cpus[node] += cpus
        free_gpus[node] += gpus
        while running and running[0][0] <= now:  # every run ending at the same time frees its node too
            _, _, other, c, g = heapq.heappop(running)
            free_cpus[other] += c
            free_gpus[other] += g
    return now


def fits(want: float, free: float, size: float) -> bool:
    """The packing rule of the local pool (harness/pool.py), Ray and this simulation alike, for CPUs or
    GPUs: a run starts where what it reserves fits in what is free of a node of `size`, or, bigger than the
    whole node (the local pool only: check_fits refuses it on a cluster), once the node is idle: it runs alone."""
    return want <= free + 1e-9 or (want > size and free >= size - 1e-9)


def _place(job: Job, free_cpus: list[int], free_gpus: list[float], cluster: Cluster) -> int | None:
    """The first node with room for `job` now, or None."""
    for node in range(cluster.nodes):
        if fits(job.cpus, free_cpus[node], cluster.cpus) and fits(job.gpus, free_gpus[node], cluster.gpus):
            return node
    return None
