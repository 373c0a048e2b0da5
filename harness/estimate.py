"""What a sweep costs before it runs: each run's time from the store's measured pace of the same
algorithm and env family, the sweep's wall clock on given nodes (harness/schedule.py) and its core-hours
(`rrlbench estimate`); and a note before runs whose budget is far beyond the thesis's (`budget_notes`).

The pace (docs/cluster.md, "What a sweep costs"): over the store's complete runs of the same algorithm
and env family, made on the same device, a run's time is fit as `fixed + x / pace`, x its env
steps per worker (the env steps summary.json counts, over the run's `workers` where its config has
them, else 1): through the origin (the median of x / wall) where every run has about the same x, else
by Theil-Sen (the median of the slopes between runs of different x, robust to a run slowed by a busy
machine), which separates start-up from the pace. A run's time is its CPU time on idle cores of its own
(`busy_s`, harness/cputime.py), which other work on the machine does not inflate, where it kept one and
ran on the CPU; else its wall clock. Evaluation is part of the pace. The runs it draws on
are the first of: those of the same spec but the seed, those of the same config (but `workers`),
those of the algorithm on the env. An unfinished run that will resume from its checkpoint costs its
start-up and the rest of its budget (`resumes_at`). Nothing here runs anything.
"""

from __future__ import annotations

import csv
import json
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.atomic import read_json
from harness.envs import FAMILIES
from harness.plugin import Resources
from harness.registry import Registry
from harness.resolve import dependencies
from harness.resources import reserved, workers_of
from harness.results import stored_runs
from harness.schedule import Cluster, Job, check_fits, simulate
from harness.spec import RunSpec, run_id
from harness.store import CHECKPOINT, METRICS, SPEC, Store, budget_done

FAR_BEYOND = 10  # a budget this many times the thesis's gets a note
SPREAD = 1.5  # runs whose env steps per worker differ by this factor fit a start-up apart from the pace
PAIR_SPREAD = 1.2  # the Theil-Sen slopes are taken between runs this far apart in env steps per worker
MEASURE_SHARE = 0.02  # the short run suggested to measure a missing pace: this share of the budget, or two evaluation points


def duration(seconds: float) -> str:
    for unit, size in (("days", 86400.0), ("hours", 3600.0), ("minutes", 60.0)):
        if seconds >= 2 * size:
            value = seconds / size
            return f"{value:.1f} {unit}" if value < 10 else f"{value:.0f} {unit}"
    return f"{seconds:.0f} s"


# ---------------------------------------------------------------- paces


@dataclass(frozen=True)
class Measured:
    """One complete stored run, as a measurement of pace."""

    run_id: str
    spec: dict[str, Any]
    device: str
    cpu: str
    env_steps: float
    episodes: float
    wall_s: float
    busy_s: float | None = None  # its CPU time on idle cores of its own (harness/cputime.py); None: not kept

    @property
    def by_cpu_time(self) -> bool:
        """Whether a pace reads its CPU time (a CPU run that kept one: another load on the machine does not
        inflate it) rather than its wall clock."""
        return self.busy_s is not None and self.busy_s > 0 and self.device == "cpu"

    @property
    def seconds(self) -> float:
        """Its time as a pace reads it."""
        return self.busy_s if self.busy_s is not None and self.by_cpu_time else self.wall_s

    @property
    def workers(self) -> int:
        return workers_of(self.spec.get("config") or {})

    @property
    def x(self) -> float:
        return self.env_steps / self.workers

    @property
    def used(self) -> float | None:
        """The share of its budget the run used (a schedule that ends early uses less), in its own unit."""
        steps, episodes = self.spec.get("steps"), self.spec.get("episodes")
        if isinstance(steps, int) and steps > 0:
            return min(1.0, self.env_steps / steps)
        if isinstance(episodes, int) and episodes > 0:
            return min(1.0, self.episodes / episodes)
        return None


def measured_runs(root: Path) -> list[Measured]:
    """Every complete run of the store with its env steps and wall clock; none for a folder that is no store."""
    if not (root / "runs").is_dir():
        return []
    out = []
    for r in stored_runs(root):
        steps, episodes, wall = (r.summary.get(k) for k in ("env_steps", "episodes", "wall_s"))
        if r.status != "complete" or not isinstance(steps, (int, float)) or not isinstance(wall, (int, float)) or min(steps, wall) <= 0:
            continue
        episodes = episodes if isinstance(episodes, (int, float)) else 0
        doc = read_json(r.folder / SPEC) if r.folder else None
        device = str(doc.get("device", "cpu")) if isinstance(doc, dict) else "cpu"
        cpu = str(r.provenance.get("cpu") or "an unrecorded CPU")
        busy = r.summary.get("busy_s")
        busy = float(busy) if isinstance(busy, (int, float)) and not isinstance(busy, bool) else None
        out.append(Measured(r.run_id, r.spec, device, cpu, float(steps), float(episodes), float(wall), busy))
    return out


@dataclass(frozen=True)
class Pace:
    """A wall clock of `fixed_s + step_s * x` for a run of x env steps per worker, from `runs`."""

    fixed_s: float
    step_s: float  # seconds per env step of one worker
    steps_per_episode: float  # env steps per budget episode, for an episodes budget
    used: float  # the share of its budget a run uses (below 1 for a schedule that ends early)
    runs: tuple[str, ...]
    cpus: tuple[str, ...]  # the CPU kind of each
    basis: str  # which runs: "the same spec but the seed", "the same config", "every ALGO run on ENV"
    budgets: tuple[float, ...] = ()  # the runs' budgets per worker, in their units (one value: start-up is inside the pace)
    by_cpu_time: int = 0  # how many of the runs were timed by their CPU time (the others by their wall clock)

    @property
    def rate(self) -> float:
        """Env steps per second per worker."""
        return 1.0 / self.step_s

    def env_steps(self, spec: RunSpec) -> float:
        unit, budget = spec.budget
        per = 1.0 if unit == "steps" else self.steps_per_episode
        return float(budget or 0) * per * self.used

    def seconds(self, spec: RunSpec, cores: int | None = None, done: float = 0.0) -> float:
        """The run's wall clock; `cores` fewer than its workers (a run bigger than the machine) share them;
        `done` budget units already behind it (a run that resumes from its checkpoint) cost nothing but
        the start-up."""
        workers = workers_of(spec.config)
        parallel = min(workers, cores) if cores else workers
        budget = float(spec.budget[1] or 0) * self.used
        left = max(0.0, 1.0 - done / budget) if budget > 0 else 1.0
        return self.fixed_s + self.step_s * self.env_steps(spec) * left / parallel

    def scaled_start_up(self, spec: RunSpec) -> bool:
        """Whether `spec`'s budget is far from the one budget its runs had: their start-up (and first
        evaluation), inside the pace, then scales with the budget (a second budget measured sets it apart)."""
        if len(self.budgets) != 1:
            return False
        own = float(spec.budget[1] or 0) / workers_of(spec.config)
        return not self.budgets[0] / SPREAD <= own <= SPREAD * self.budgets[0]

    def kinds(self) -> str:
        """The CPU kinds it was measured on, with how many runs each."""
        count: dict[str, int] = {}
        for kind in self.cpus:
            count[kind] = count.get(kind, 0) + 1
        return ", ".join(f"{k} x{n}" if len(count) > 1 else k for k, n in sorted(count.items(), key=lambda kv: -kv[1]))


def _same_but_seed(spec: dict[str, Any]) -> str:
    return json.dumps({k: v for k, v in spec.items() if k != "seed"}, sort_keys=True)


def _config_but_workers(spec: dict[str, Any]) -> str:
    return json.dumps({k: v for k, v in (spec.get("config") or {}).items() if k != "workers"}, sort_keys=True)


def fit(xs: list[float], ys: list[float], spread: bool = True) -> tuple[float, float]:
    """(fixed, per unit of x) of `y = fixed + per * x`: Theil-Sen where the xs spread (and `spread`: the
    runs' budgets do, not only how early each stopped), else through 0."""
    origin = (0.0, statistics.median(y / x for x, y in zip(xs, ys, strict=True)))
    if not spread or max(xs) < SPREAD * min(xs):
        return origin
    slopes = [(ys[j] - ys[i]) / (xs[j] - xs[i]) for i in range(len(xs)) for j in range(len(xs)) if xs[j] >= PAIR_SPREAD * xs[i]]
    per = statistics.median(slopes)
    if per <= 0:
        return origin
    fixed = statistics.median(y - per * x for x, y in zip(xs, ys, strict=True))
    return max(0.0, min(fixed, min(ys))), per


def pace_for(spec: RunSpec, measured: list[Measured], device: str | None = "cpu") -> Pace | None:
    """The pace of `spec` from the measured runs nearest it (see the module's text), made on `device` (None:
    any, for a run that computes on the CPU whatever the device); None where none is stored."""
    family = [
        m for m in measured if (m.spec.get("algorithm"), m.spec.get("env")) == (spec.algorithm, spec.env) and device in (None, m.device)
    ]
    own = spec.to_dict()
    tiers = (
        ("the same spec but the seed", [m for m in family if _same_but_seed(m.spec) == _same_but_seed(own)]),
        ("the same config", [m for m in family if _config_but_workers(m.spec) == _config_but_workers(own)]),
        (f"every {spec.algorithm} run on {spec.env}", family),
    )
    basis, pool = next(((b, p) for b, p in tiers if p), ("", []))
    if not pool:
        return None
    budgets = [float(b) / m.workers for m in pool if isinstance(b := m.spec.get("steps") or m.spec.get("episodes"), int)]
    spread = bool(budgets) and max(budgets) >= SPREAD * min(budgets)
    fixed, per = fit([m.x for m in pool], [m.seconds for m in pool], spread)
    unit = spec.budget[0]
    shares = [u for m in pool if (u := m.used) is not None and (m.spec.get("steps") is not None) == (unit == "steps")]
    per_episode = [m.env_steps / m.episodes for m in pool if m.episodes > 0]
    return Pace(
        fixed_s=fixed,
        step_s=per,
        steps_per_episode=statistics.median(per_episode) if per_episode else 1.0,
        used=statistics.median(shares) if shares else 1.0,
        runs=tuple(m.run_id for m in pool),
        cpus=tuple(m.cpu for m in pool),
        basis=basis,
        budgets=tuple(sorted(set(budgets))),
        by_cpu_time=sum(m.by_cpu_time for m in pool),
    )


# ---------------------------------------------------------------- a sweep


@dataclass(frozen=True)
class RunEstimate:
    spec: RunSpec
    run_id: str
    reserves: Resources
    pace: Pace | None
    seconds: float | None  # None: no pace
    complete: bool  # already complete in the store: it costs nothing
    done: int = 0  # budget units behind it: an unfinished run that resumes from its checkpoint (resumes_at)


@dataclass(frozen=True)
class SweepEstimate:
    runs: tuple[RunEstimate, ...]  # the sweep's own runs, then the runs they need that go first
    cluster: Cluster
    wall_s: float  # the sweep's wall clock, runs without a pace left out
    core_hours: float  # CPUs reserved x time, over the runs that run

    @property
    def todo(self) -> list[RunEstimate]:
        return [r for r in self.runs if not r.complete]

    @property
    def skipped(self) -> int:
        return sum(r.complete for r in self.runs)

    @property
    def missing(self) -> list[RunEstimate]:
        return [r for r in self.todo if r.seconds is None]


def measure_command(spec: RunSpec, root: Path, device: str = "cpu") -> str:
    """A short run of `spec`'s algorithm and env that gives the store a pace for it."""
    unit, budget = spec.budget
    budget = budget or 1
    short = max(1, int(float(f"{budget * MEASURE_SHARE:.2g}")), min(budget, 2 * (spec.eval_every or 0)))  # two evaluation points
    parts = [f"rrlbench run {spec.algorithm} --env {spec.env} --reward {spec.reward} --{unit} {short}"]
    if spec.eval_every is not None:
        parts.append(f"--eval-every {min(spec.eval_every, short)}")
    if spec.eval_episodes is not None:
        parts.append(f"--eval-episodes {spec.eval_episodes}")
    if "workers" in spec.config:
        parts.append(f"--set workers={spec.config['workers']}")
    if device != "cpu":
        parts.append(f"--device {device}")
    parts.append(f"--results {root}")
    return " ".join(parts)


def resumes_at(folder: Path, spec: RunSpec, resumable: bool) -> int:
    """Budget units an unfinished run of a resumable plugin has behind it: its last evaluation point in
    metrics.csv where a checkpoint lies beside it (the runner resumes there; at most one point past the
    checkpoint, if the run was stopped between the two writes), else 0. Reads no checkpoint."""
    if not resumable or not (folder / CHECKPOINT).is_file():
        return 0
    try:
        with (folder / METRICS).open(newline="") as f:
            return budget_done(list(csv.DictReader(f)), spec.budget[0])
    except (OSError, ValueError, csv.Error):
        return 0


def estimate(
    specs: list[RunSpec], root: Path, cluster: Cluster, reg: Registry, device: str = "cpu", count_complete: bool = False
) -> SweepEstimate:
    """The cost of sweeping the resolved `specs` into the store at `root` on `cluster`: the runs they need
    go first, in waves, as the runner sends them; runs complete in the store cost nothing unless
    `count_complete` (the sweep into an empty store)."""
    measured = measured_runs(root)
    store = Store(root)
    unique = {run_id(s): s for s in specs}

    def done(rid: str) -> bool:
        return not count_complete and store.summary(rid) is not None

    todo = [s for rid, s in unique.items() if not done(rid)]
    waves = [[s for s in wave if not done(run_id(s))] for wave in dependencies(todo, reg)] if todo else []
    first = {run_id(s) for wave in waves for s in wave}
    waves.append([s for rid, s in unique.items() if rid not in first])
    local_cores = cluster.cpus if cluster.local else None
    runs: list[RunEstimate] = []
    wall, core_s = 0.0, 0.0
    for wave in waves:
        jobs = []
        for spec in wave:
            rid = run_id(spec)
            want = reserved(spec, device, reg)
            pace = pace_for(spec, measured, device if want.gpus else None)  # a run on the CPU only: any device's runs
            complete = done(rid)
            behind = 0 if complete or count_complete else resumes_at(store.run_dir(rid), spec, reg.algorithm(spec.algorithm).resumable)
            seconds = pace.seconds(spec, local_cores, behind) if pace else None
            runs.append(RunEstimate(spec, rid, want, pace, seconds, complete, behind))
            if not complete:
                workers = workers_of(spec.config)
                name = f"{spec.label} on {spec.env}" + (f" with {workers} workers" if workers > 1 else "")
                check_fits([Job(name, want.cpus, 0.0, want.gpus)], cluster)  # refused with or without a pace
            if not complete and seconds is not None:
                jobs.append(Job(rid, want.cpus, seconds, want.gpus))
                core_s += min(want.cpus, cluster.cpus) * seconds
        wall += simulate(jobs, cluster) if jobs else 0.0
    own = set(unique)
    ordered = [r for r in runs if r.run_id in own] + [r for r in runs if r.run_id not in own]
    return SweepEstimate(tuple(ordered), cluster, wall, core_s / 3600)


# ---------------------------------------------------------------- budgets far beyond the thesis's (reproduce, run)


def seconds_per_unit(root: Path, algorithm: str, env: str, unit: str) -> tuple[float, int] | None:
    """Median wall seconds per budget unit over the store's complete runs of (algorithm, env)
    budgeted in `unit`, and how many runs that is; None when it holds none."""
    if not (root / "runs").is_dir():
        return None
    rates = []
    for r in stored_runs(root):
        ran_unit, ran = r.budget
        wall = r.summary.get("wall_s")
        if r.status == "complete" and r.cell[:2] == (algorithm, env) and ran_unit == unit and ran and isinstance(wall, (int, float)):
            rates.append(float(wall) / ran)
    return (statistics.median(rates), len(rates)) if rates else None


def budget_notes(specs: list[RunSpec], root: Path) -> list[str]:
    """One sentence per (algorithm, env, budget) far beyond the thesis's budget for that env, with the
    time the store's runs predict; nothing for budgets within FAR_BEYOND times the thesis's."""
    notes = []
    for algorithm, env, unit, budget in dict.fromkeys((s.algorithm, s.env, *s.budget) for s in specs):
        family = FAMILIES.get(env)
        if family is None or family.thesis_budget is None or budget is None:
            continue
        thesis_unit, thesis = family.thesis_budget
        if unit != thesis_unit or budget < FAR_BEYOND * thesis:
            continue
        rate = seconds_per_unit(root, algorithm, env, unit)
        if rate is None:
            eta = f"{root} holds no complete {algorithm} run on {env} to estimate its time from"
        else:
            eta = f"about {duration(rate[0] * budget)} a run on this machine, at the pace of the {rate[1]} complete one(s) in {root}"
        notes.append(f"note: {algorithm} on {env}: {budget:,} {unit} is {budget / thesis:,.0f}x the thesis's {thesis:,}; {eta}")
    return notes
