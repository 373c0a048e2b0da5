"""Runs resolved specs: one in this process, or a sweep over a local process pool or Ray.

Finished runs (a summary.json whose files check out) are skipped; damaged ones are redone; an
unfinished run of a resumable algorithm continues from its last checkpoint; a run that raises is
marked failed and the sweep goes on. Local workers are forked from a fork server that has only
imported torch, MuJoCo and the harness, so each starts clean, without importing them again.
Each run holds the CPUs (and GPU) its plugin reserves (harness/resources.py): the local pool packs
runs into its cores; with Ray each run is a task asking for exactly those (harness/ray_executor.py),
which writes its run folder into DIR where its node sees DIR, and otherwise sends it back.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import signal
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness import pool, ray_executor, registry
from harness.cputime import CpuClock, busy_s
from harness.envs import FAMILIES, headline_metrics
from harness.errors import InputError, Interrupted
from harness.plugin import Dependency, Resources, RunContext
from harness.progress import ProgressFile, SweepDisplay
from harness.provenance import provenance
from harness.resolve import dependencies, needs, resolve_config
from harness.resources import reserved, workers_of
from harness.spec import RunSpec, run_id
from harness.store import CHECKPOINT, CHECKSUMS, CLOCKS, METRICS, NOT_TABULATED, PROGRESS, REBUILT, Store, budget_done
from harness.telemetry import MetricsLog, NonFinite, Recording, RecordingError, RecordOptions

TORCH_THREADS = 1  # runs are single-threaded; parallelism comes from workers
EXECUTORS = ("local", "ray")
DEFAULT_RECORD = RecordOptions()


@dataclass(frozen=True)
class Outcome:
    run_id: str
    spec: RunSpec
    status: str  # "done", "skipped" (already complete), "failed", or "pending" (not run, or unfinished)
    summary: dict[str, Any] | None = None
    error: str | None = None
    notes: tuple[str, ...] = ()  # what the harness noticed: a damaged run redone, a resumed run


def _set_threads() -> int:
    import torch

    torch.set_num_threads(TORCH_THREADS)
    return torch.get_num_threads()


def execute(spec: RunSpec, root: str, device: str = "cpu", record: RecordOptions = DEFAULT_RECORD) -> Outcome:
    """Run one resolved spec into the store at `root` (in whichever process calls it); `record`
    says how much goes into its recording (not part of the run id: it never changes the numbers)."""
    rid = run_id(spec)
    store = Store(root)
    done, problem = store.verify(rid)
    if done is not None:
        return Outcome(rid, spec, "skipped", done)
    notes = [f"{problem}; redoing the run"] if problem else []
    reg = registry.load()
    algo = reg.algorithm(spec.algorithm)
    config = resolve_config(algo, spec.config)
    provided: dict[str, Dependency] = {}
    for name, dep in needs(spec, reg).items():
        got, dependency = provide(dep, root, device, record)
        notes += [f"needs {got.run_id}: {note}" for note in got.notes]
        if dependency is None:
            error = f"the run it needs, {got.run_id}, failed: {got.error}"
            store.fail(rid, error, "")
            return Outcome(rid, spec, "failed", error=error, notes=tuple(notes))
        provided[name] = dependency
    threads = _set_threads()
    folder = store.run_dir(rid)
    resume, metrics, frame = None, None, 0
    carried: tuple[float, float] | None = (0.0, 0.0)
    if not problem and algo.resumable and (folder / CHECKPOINT).exists():
        from harness import checkpoint

        try:
            resume = checkpoint.load(folder / CHECKPOINT)
            meta = resume["resume_meta"]
            if meta["run_id"] != rid:
                raise ValueError("it belongs to another run")
            metrics = MetricsLog(folder / METRICS, keep_rows=meta["metrics_rows"], elapsed=meta["wall_s"])
            frame = int(meta.get("rollout_frame", 0))
            carried = (float(meta["cpu_s"][0]), float(meta["cpu_s"][1])) if "cpu_s" in meta else None  # None: from before busy_s
            how = "" if algo.resume_exact else "; not bit for bit: the run notes where"
            notes.append(f"resumed from its checkpoint ({meta['metrics_rows']} evaluation points, {meta['wall_s']:.0f} s in{how})")
        except (InputError, KeyError, TypeError, ValueError, OSError) as exc:
            resume, metrics, frame, carried = None, None, 0, (0.0, 0.0)
            notes.append(f"its checkpoint could not be used ({exc}); starting again from zero")
    doc = {"run_id": rid, "spec": spec.to_dict(), "device": device, "record": record.as_dict()}
    doc["provenance"] = {**provenance(), "torch_threads": threads}
    store.begin(rid, doc, resume=resume is not None)
    metrics = metrics or MetricsLog(folder / METRICS)
    recording = Recording(folder, rid, spec.env, record, frame, algo.rollout_states) if record.record else None
    unit, total = spec.budget
    at = budget_done(metrics.rows, unit)
    progress = ProgressFile(folder / PROGRESS, unit, int(total or 0), FAMILIES[spec.env].headline[0], at)
    ctx = RunContext(
        spec=spec,
        config=config,
        run_dir=folder,
        metrics=metrics,
        device=device,
        resume=resume,
        recording=recording,
        needs=provided,
        progress=progress,
        cpu=CpuClock(carried) if carried is not None else None,
    )
    error, trace, figures = "", "", {}
    try:
        figures = algo.train(ctx)
        missing = [k for k in ("episodes", "env_steps", *FAMILIES[spec.env].metric_names) if k not in figures]
        if missing:
            raise RuntimeError(f"{spec.algorithm} returned no {', '.join(missing)}")
        bad = [k for k, v in figures.items() if isinstance(v, float) and not math.isfinite(v)]
        if bad:
            raise NonFinite(f"its final figures are not finite ({', '.join(f'{k}={figures[k]}' for k in bad)})")
    except RecordingError as exc:  # its message is the one sentence
        error, trace = str(exc), traceback.format_exc()
    except Exception as exc:
        error, trace = f"{type(exc).__name__}: {exc}", traceback.format_exc()
    finally:
        if recording is not None:  # also after an exception: the recording up to the crash, with its footer
            try:
                recording.close()
            except RecordingError as exc:  # e.g. a full disk: a run whose recording is broken is not complete
                error = error or str(exc)
            except (OSError, RuntimeError) as exc:
                error = error or f"its recording could not be written ({type(exc).__name__}: {exc})"
    if not error:
        base = {"run_id": rid, "algorithm": spec.algorithm, "env": spec.env, "reward": spec.reward, "seed": spec.seed}
        try:
            clocks = {"wall_s": metrics.elapsed()}
            if ctx.cpu is not None:
                clocks["busy_s"] = busy_s(ctx.cpu.spent(), workers_of(config))
            store.finish(rid, {**base, **figures, **clocks})
        except OSError as exc:
            error = f"its summary could not be written ({exc.strerror or exc})"
    error = (store.gone(rid) or error) if error else ""  # a folder deleted under the run says so, whatever failed first
    if error:
        try:
            store.fail(rid, error, trace)
        except OSError:  # the store cannot take even the failure record: the folder stays unfinished, redone next time
            notes.append("its failure could not be recorded in the store")
        return Outcome(rid, spec, "failed", error=error, notes=tuple(notes))
    return Outcome(rid, spec, "done", store.summary(rid), notes=tuple(notes))


def provide(spec: RunSpec, root: str, device: str = "cpu", record: RecordOptions = DEFAULT_RECORD) -> tuple[Outcome, Dependency | None]:
    """A run another run needs, finished and with its checkpoint: run into the store if it is not
    complete there. A complete run whose checkpoint.pt the store does not keep (committed stores
    leave checkpoints out) is never overwritten: it is trained again, from the same spec and seed,
    into DIR/rebuilt/, and a note says whether its figures match the stored ones."""
    rid = run_id(spec)
    store = Store(root)
    stored = store.summary(rid)
    if stored is not None and (store.run_dir(rid) / CHECKPOINT).is_file():
        return Outcome(rid, spec, "skipped", stored), Dependency(rid, store.run_dir(rid), stored)
    if stored is None:
        out = execute(spec, root, device, record)
        if out.status != "done" or out.summary is None:
            return out, None
        return out, Dependency(rid, store.run_dir(rid), out.summary)
    rebuilt = Store(Path(root) / REBUILT)
    out = execute(spec, str(rebuilt.root), device, record)
    if out.status == "failed" or out.summary is None:
        return out, None
    same = _figures(out.summary) == _figures(stored)
    match = "figures identical to the stored run's" if same else "figures DIFFER from the stored run's"
    note = f"the store keeps no checkpoint of this complete run: trained again into {REBUILT}/ ({match})"
    out = Outcome(out.run_id, spec, out.status, out.summary, out.error, (*out.notes, note))
    return out, Dependency(rid, rebuilt.run_dir(rid), out.summary or {})


def _figures(summary: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in summary.items() if k not in (*CLOCKS, *CHECKSUMS)}


def _provide(spec: RunSpec, root: str, device: str, record: RecordOptions) -> Outcome:
    """`provide` as a pool or Ray task (its Outcome only: a Dependency is found again by the run that needs it)."""
    return provide(spec, root, device, record)[0]


# ---------------------------------------------------------------- sweeps


Task = Callable[[RunSpec, str, str, RecordOptions], Outcome]
WORKER_IMPORTS = ("torch", "mujoco", "harness.runner")  # what a pool worker imports before its first run


def warm_pool(executor: str, workers: int) -> None:
    """For a sweep over local workers: start the pool's fork server now, so that its imports
    (WORKER_IMPORTS, once for every worker) run while this process loads the plugins."""
    if executor == "local" and workers > 1:
        pool.start_server(WORKER_IMPORTS)


def _alone(want: Resources, cores: int) -> tuple[str, ...]:
    """The note on a run bigger than the pool or local Ray instance it ran on (it ran alone there)."""
    if cores < 1 or want.cpus <= cores:
        return ()
    return (f"it reserves {want.cpus} CPUs, more than the {cores} the sweep may use (--workers): it ran alone, on {cores}",)


def _noted(out: Outcome, notes: tuple[str, ...]) -> Outcome:
    return Outcome(out.run_id, out.spec, out.status, out.summary, out.error, (*out.notes, *notes)) if notes else out


def _local(
    todo: list[tuple[str, RunSpec]],
    root: str,
    workers: int,
    device: str,
    record: RecordOptions,
    sizes: dict[str, Resources],
    task: Task = execute,
) -> Iterator[Outcome]:
    """Runs on a pool of `workers` cores, packed by the CPUs each reserves (harness/pool.py)."""
    if workers <= 1 or len(todo) <= 1:
        for rid, spec in todo:
            yield _noted(task(spec, root, device, record), _alone(sizes[rid], workers))
        return
    specs = dict(todo)
    cpus = {rid: sizes[rid].cpus for rid, _ in todo}
    for done in pool.imap(task, [(rid, (spec, root, device, record)) for rid, spec in todo], workers, cpus):
        rid = str(done.key)
        if done.status == "ok":
            yield _noted(done.value, _alone(sizes[rid], workers))
        elif done.status == "died":  # killed, out of memory: this run only; the pool goes on with a fresh worker
            error = f"{done.value} during the run"
            Store(root).fail(rid, error, "")
            yield Outcome(rid, specs[rid], "failed", error=error)
        else:  # raised outside the run's own error handling
            yield Outcome(rid, specs[rid], "failed", error=str(done.value))


def _ray(
    todo: list[tuple[str, RunSpec]],
    root: str,
    device: str,
    record: RecordOptions,
    cluster: ray_executor.Cluster,
    sizes: dict[str, Resources],
    task: Task = execute,
) -> Iterator[Outcome]:
    """Runs as Ray tasks, each asking for its reservation (harness/ray_executor.py)."""
    reg = registry.load()
    specs = dict(todo)
    items = [(rid, spec, sizes[rid], [run_id(d) for d in _needed(spec, reg)]) for rid, spec in todo]
    for end in ray_executor.imap(task, items, root, device, record, cluster):
        if end.outcome is None:
            with contextlib.suppress(OSError):
                Store(root).fail(end.key, end.error, end.trace)
            yield Outcome(end.key, specs[end.key], "failed", error=end.error)
        else:
            yield _noted(end.outcome, (*end.notes, *_alone(sizes[end.key], int(cluster.cpus) if cluster.local else 0)))


def _needed(spec: RunSpec, reg: registry.Registry) -> list[RunSpec]:
    """Every run `spec` needs, and the runs those need."""
    out = []
    for dep in needs(spec, reg).values():
        out += [dep, *_needed(dep, reg)]
    return out


def stored(specs: list[RunSpec], root: str) -> list[Outcome]:
    """What the store holds for each spec (duplicates once), running nothing: complete runs as
    "skipped", failed ones with their error, the rest "pending"."""
    store = Store(root)
    outcomes = []
    for rid, spec in {run_id(s): s for s in specs}.items():
        if (done := store.summary(rid)) is not None:
            outcomes.append(Outcome(rid, spec, "skipped", done))
        elif isinstance(failed := store.failure(rid), dict):
            outcomes.append(Outcome(rid, spec, "failed", error=str(failed.get("error"))))
        else:
            outcomes.append(Outcome(rid, spec, "pending"))
    return outcomes


def sweep(
    specs: list[RunSpec],
    root: str,
    workers: int = 1,
    device: str = "cpu",
    executor: str = "local",
    address: str | None = None,
    progress: bool = True,
    record: RecordOptions = DEFAULT_RECORD,
) -> list[Outcome]:
    """Run every spec (duplicates once), in spec order in the result; keeps going past failures.

    The runs they need (`Algorithm.needs`) go first, in waves, so that two runs needing the same
    run never train it twice; their outcomes come back as notes of the runs that needed them.
    Each run holds the CPUs (and GPU) it reserves (harness/resources.py): the local pool packs them
    into `workers` cores; Ray asks for them, and refuses a run no node can take before any starts."""
    root = str(Path(root).resolve())  # Ray workers and spawned processes may not share our cwd
    outcomes = {o.run_id: o for o in stored(specs, root)}
    todo = [(o.run_id, o.spec) for o in outcomes.values() if o.status != "skipped"]
    reg = registry.load()
    waves = dependencies([spec for _, spec in todo], reg) if todo else []
    plan = [[(run_id(s), s) for s in wave] for wave in waves]
    first = {rid for wave in plan for rid, _ in wave}
    plan.append([(rid, spec) for rid, spec in todo if rid not in first])
    sizes = {rid: reserved(spec, device, reg) for wave in plan for rid, spec in wave}
    ray_was_up = executor == "ray" and ray_executor.up()
    finished = 0
    try:
        cluster = None
        if executor == "ray" and todo:
            cluster = ray_executor.connect(address, workers, root)
            ray_executor.check(cluster, sizes)
        shown = [(rid, spec) for wave in plan for rid, spec in wave] if progress else []
        with SweepDisplay(shown, Path(root), workers) as display:
            for i, wave in enumerate(plan):
                task: Task = execute if i == len(plan) - 1 else _provide
                if cluster is not None:
                    runs = _ray(wave, root, device, record, cluster, sizes, task)
                else:
                    runs = _local(wave, root, workers, device, record, sizes, task)
                for outcome in runs:
                    if outcome.run_id in outcomes:
                        outcomes[outcome.run_id] = outcome
                        finished += outcome.status == "done"
                    display.finished(outcome.run_id, outcome.status, outcome.summary, outcome.error)
    except KeyboardInterrupt:
        raise Interrupted(signal.SIGINT, finished, len(todo) - finished) from None
    except Interrupted as exc:
        raise Interrupted(exc.signum, finished, len(todo) - finished) from None
    finally:
        if executor == "ray":
            ray_executor.release(root)
        if executor == "ray" and not ray_was_up and ray_executor.up():
            import ray

            ray.shutdown()
    return list(outcomes.values())


# ---------------------------------------------------------------- the sweep's table

TABLE_FIRST = ("episodes", "env_steps", *headline_metrics())
TABLE_LAST = ("wall_s", "error")
TABLE_DROP = NOT_TABULATED


def select(specs: list[RunSpec], names: list[str], what: str) -> list[RunSpec]:
    """The specs of the algorithms (or variants, by label) named by `reproduce --only`; all when none is."""
    if not names:
        return specs
    labels = list(dict.fromkeys(s.label for s in specs))
    if unknown := [n for n in names if n not in labels]:
        raise InputError(f"--only {unknown[0]}: {what} runs no such algorithm (it runs {', '.join(labels)})")
    return [s for s in specs if s.label in names]


def profile_table(specs: list[RunSpec], outcomes: list[Outcome], root: str, profile: str) -> str:
    """runs.csv of a profile's runs (`specs`): the sweep's `outcomes`, the runs it left out (--only) as stored."""
    ran = {o.run_id: o for o in outcomes}
    table = ran | {o.run_id: o for o in stored([s for s in specs if run_id(s) not in ran], root)}
    return runs_table([table[r] for r in dict.fromkeys(map(run_id, specs))], profile)


def runs_table(outcomes: list[Outcome], profile: str) -> str:
    """One row per run of the sweep: its spec, status, summary figures (headline ones first) or error."""
    rows: list[dict[str, Any]] = []
    for o in outcomes:
        row = {"run_id": o.run_id, "algorithm": o.spec.label, "env": o.spec.env, "reward": o.spec.reward, "seed": o.spec.seed}
        row |= {"profile": profile, "status": {"failed": "failed", "pending": "pending"}.get(o.status, "complete")}
        figures = {k: v for k, v in (o.summary or {}).items() if k not in row and k not in TABLE_DROP and not isinstance(v, (dict, list))}
        rows.append(row | figures | {"error": o.error or ""})
    keys = {k for row in rows for k in row}
    head = [k for k in rows[0] if k in ("run_id", "algorithm", "env", "reward", "seed", "profile", "status")] if rows else []
    columns = head + [k for k in TABLE_FIRST if k in keys]
    columns += sorted(keys - set(columns) - set(TABLE_LAST)) + list(TABLE_LAST)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()
