"""The Ray executor: each run a Ray task that asks for exactly the CPUs and GPUs the run reserves.

`connect` starts a local instance (`num_cpus` the sweep's --workers) or joins a cluster (`--address`,
with the project's code as the tasks' `working_dir`) and refuses, before any run starts, a run that
asks for more CPUs or GPUs than any alive node has. On a local instance a run bigger than the instance
asks for all of it, so it runs alone, as on the local pool.

Where the tasks write: the driver writes a marker holding a fresh token into the results folder
(`MARKER`). A task that finds it on its node writes its run folder there (a shared folder, or one
machine); one that does not runs into a temporary store of its node's own, seeded with the folders its
run needs from the driver's store (its own unfinished attempt, the runs it needs), and returns its run
folders through Ray's object store; the driver writes them into its store (harness/transfer.py).
"""

from __future__ import annotations

import contextlib
import secrets
import signal
import socket
import tempfile
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness import transfer
from harness.atomic import atomic_write_text
from harness.errors import InputError
from harness.plugin import Resources
from harness.provenance import git_environment
from harness.schedule import refuse_unplaceable

# A run whose Ray worker or node died (not one that raised) is tried again up to this many times. That is
# safe: a run is idempotent and resumable (execute skips a finished run, resumes a checkpointed one and
# starts any other afresh), so a retry redoes at most the part since the last checkpoint it can reach.
RAY_RETRIES = 2
# What does not go to a cluster with the project's code: gitignore patterns from the project folder
# ("/x" is that folder's x; no trailing "/", so Ray skips a directory without walking into it).
RAY_EXCLUDES = (
    *("/.git", "/.venv", "/.nox", "/.bench", "/.benchmarks", "/.mypy_cache", "/.ruff_cache", "/.pytest_cache", "/.ci"),
    *("/build", "/dist", "/results", "/exports", "/rebuilt", "/docs"),
    *("__pycache__", "*.egg-info", "*.rrd", "*.pt", "*.png", "MUJOCO_LOG.TXT", ".rrlbench.lock"),
)
MARKER = ".rrlbench-driver"  # DIR/.rrlbench-driver: the sweep's token; a task that reads it there shares the folder


def runtime_env(root: str) -> dict[str, Any]:
    """The project's code for the tasks of a cluster (`working_dir`: unpacked on each node, first on the
    tasks' sys.path, so they import it rather than a node's own copy); nothing when harness/ is not in a
    source checkout (an installed package: every node has its own)."""
    import harness

    source = Path(harness.__file__).resolve().parent.parent
    if not (source / "pyproject.toml").is_file():
        return {}
    excludes = list(RAY_EXCLUDES)
    if Path(root).is_relative_to(source) and Path(root) != source:  # --results inside the checkout
        excludes.append("/" + Path(root).relative_to(source).as_posix())
    # The shipped copy has no .git: the driver's commit goes with it, for every run's provenance.
    git = {k: v for k, v in git_environment().items() if v}
    return {"working_dir": str(source), "excludes": excludes, **({"env_vars": git} if git else {})}


def answers(address: str) -> None:
    """Refuse a HOST:PORT where nothing listens, in seconds: Ray itself retries such an address for
    about a quarter of an hour, deaf to Ctrl-C for up to a minute at a time."""
    host, _, port = address.rpartition(":")
    if "://" in address or not host or not port.isdigit():  # "auto", "ray://...": left to Ray
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=5).close()
    except OSError as exc:
        raise InputError(f"nothing answers at {address} ({exc}): is the head node up (`ray start --head`) and its port open?") from None


@contextlib.contextmanager
def through_ray() -> Iterator[None]:
    """Around a Ray call: the harness's SIGTERM handler is in place after it, and its `Interrupted`
    comes out as anywhere else (Ray's signal check lets only KeyboardInterrupt and SystemExit out,
    as a new KeyboardInterrupt: the handler's exception is kept aside and raised in its place)."""
    previous = signal.getsignal(signal.SIGTERM)
    if threading.current_thread() is not threading.main_thread() or not callable(previous):
        yield
        return
    carried: list[BaseException] = []

    def carry(signum: int, frame: Any) -> None:
        try:
            previous(signum, frame)
        except (KeyboardInterrupt, SystemExit):
            raise
        except BaseException as exc:
            carried.append(exc)
            raise KeyboardInterrupt from None

    signal.signal(signal.SIGTERM, carry)
    try:
        yield
    except KeyboardInterrupt:
        if carried:
            raise carried[0] from None
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)


def up() -> bool:
    try:
        import ray
    except ImportError:
        return False
    return bool(ray.is_initialized())


@dataclass(frozen=True)
class Cluster:
    """What the sweep runs on: each alive node's (CPUs, GPUs), whether it is a local instance, and the
    token of this sweep's marker in the results folder."""

    nodes: tuple[tuple[float, float], ...]
    local: bool
    token: str

    @property
    def cpus(self) -> float:
        return max((c for c, _ in self.nodes), default=0.0)

    @property
    def gpus(self) -> float:
        return max((g for _, g in self.nodes), default=0.0)

    def ask(self, want: Resources) -> Resources:
        """What a task asks Ray for: the run's reservation; on a local instance at most all of it."""
        return Resources(min(want.cpus, max(1, int(self.cpus))), want.gpus) if self.local else want


def connect(address: str | None, workers: int, root: str) -> Cluster:
    """Start a local Ray instance of `workers` CPUs, or join the cluster at `address` (left as it is when
    this process is already connected); write this sweep's marker into the results folder `root`."""
    try:
        import ray
    except ImportError:
        raise InputError("the ray executor needs Ray: pip install 'rrlbench[ray]'") from None
    if not ray.is_initialized():
        if address:
            answers(address)
        try:
            with through_ray():  # also: ray.init's own SIGTERM handler (sys.exit(15)) does not stay
                if address:
                    ray.init(address=address, runtime_env=runtime_env(root), include_dashboard=False, log_to_driver=False)
                else:
                    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        except Exception as exc:
            hint = "; with token authentication: RAY_AUTH_MODE=token and the cluster's token (RAY_AUTH_TOKEN)" if address else ""
            where = address or "a new local instance"
            raise InputError(f"cannot start or reach Ray at {where} ({type(exc).__name__}: {exc}){hint}") from None
    nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
    token = secrets.token_hex(16)
    atomic_write_text(Path(root) / MARKER, token)
    return Cluster(tuple((float(n.get("CPU", 0)), float(n.get("GPU", 0))) for n in nodes), not address, token)


def check(cluster: Cluster, runs: dict[str, Resources]) -> None:
    """One sentence, before any run starts, for a run that no alive node could ever take."""
    for rid, want in runs.items():
        asked = cluster.ask(want)
        refuse_unplaceable(f"run {rid}", asked.cpus, asked.gpus, cluster.nodes)


def release(root: str) -> None:
    """Remove the sweep's marker from the results folder."""
    (Path(root) / MARKER).unlink(missing_ok=True)


Task = Callable[..., Any]  # runner.execute or runner._provide: (spec, root, device, record) -> Outcome


def on_node(task: Task, spec: Any, root: str, device: str, record: Any, token: str, boxed: list[Any]) -> tuple[Any, transfer.Files | None]:
    """A Ray task: `task` into the driver's results folder when this node sees it (its marker holds the
    sweep's token), else into a temporary store of this node's own seeded with the run folders in
    `boxed` (a reference to them in Ray's object store, fetched only then; none on a local instance);
    then (its Outcome, the run folders it wrote or changed: None when it wrote into the driver's folder)."""
    try:
        shared = (Path(root) / MARKER).read_text() == token
    except (OSError, UnicodeDecodeError):
        shared = False
    if shared:
        return task(spec, root, device, record), None
    import ray

    inbound: transfer.Files = ray.get(boxed[0]) if boxed else {}
    with tempfile.TemporaryDirectory(prefix="rrlbench-node-") as local:
        transfer.unpack(inbound, Path(local))
        outcome = task(spec, local, device, record)
        sent = transfer.split(inbound)
        rels = {str(p.parent.relative_to(local)) for p in Path(local).glob("**/runs/*/*") if p.is_file()}
        back = {rel: files for rel in sorted(rels) if (files := transfer.pack(Path(local), [rel])) != sent.get(rel)}
        return outcome, {k: v for files in back.values() for k, v in files.items()}


@dataclass(frozen=True)
class Ended:
    """A task's end: `outcome` (the task's return), or `error` (what Ray said) and `trace`."""

    key: str
    outcome: Any = None
    error: str = ""
    trace: str = ""
    notes: tuple[str, ...] = ()


def imap(
    task: Task,
    todo: list[tuple[str, Any, Resources, list[str]]],
    root: str,
    device: str,
    record: Any,
    cluster: Cluster,
) -> Iterator[Ended]:
    """Run `task` for each (run id, spec, its reservation, the run ids whose folders it may need) as a
    Ray task asking for exactly that reservation; yields each as it ends, in the order they end. Run
    folders a task sends back go into the store at `root` before its end is yielded."""
    import ray

    remote = ray.remote(max_retries=RAY_RETRIES, retry_exceptions=False)(on_node)
    died = (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError, ray.exceptions.LocalRayletDiedError)
    pending = {}
    for rid, spec, want, needed in todo:
        asked = cluster.ask(want)
        # What the run may need of the driver's store, should its node not see it: in a list, so that Ray
        # hands the task the reference rather than the files (a node that sees the folder never fetches them).
        boxed = [] if cluster.local else [ray.put(transfer.pack(Path(root), transfer.folders([rid, *needed])))]
        ref = remote.options(num_cpus=asked.cpus, num_gpus=asked.gpus).remote(task, spec, root, device, record, cluster.token, boxed)
        pending[ref] = rid
    while pending:
        with through_ray():
            ready, _ = ray.wait(list(pending), num_returns=1)
        rid = pending.pop(ready[0])
        try:
            with through_ray():
                outcome, files = ray.get(ready[0])
        except Exception as exc:  # its process or node died at every try, it raised outside the run, or Ray lost it
            tries = f" at each of {RAY_RETRIES + 1} tries" if isinstance(exc, died) else ""
            yield Ended(rid, error=f"its Ray task failed ({type(exc).__name__}){tries}", trace=str(exc))
            continue
        notes: list[str] = []
        if files is not None:
            try:
                notes = transfer.receive(files, Path(root))
            except (OSError, ValueError, InputError) as exc:
                yield Ended(rid, error=f"its run folder came back but could not be written into the store ({exc})")
                continue
        yield Ended(rid, outcome, notes=tuple(notes))
