"""The results folder (docs/design.md, "The results store"): run folders, reading runs back.

Every file is written through harness/atomic.py (a temporary name, then renamed into place), so a
reader never sees half a file. `summary.json` is written last: a run folder without it is unfinished.
A run is complete only when all its files agree (`Store.verify`): spec.json names the run and hashes
to its id, summary.json and metrics.csv match their checksums, and each recording file kept has the
size and SHA-256 summary.json recorded when the run ended. A run writes into the folder it began in
only while that folder exists (`atomic.hold`): one deleted under it is never filled again.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import fcntl
import hashlib
import json
import math
import os
import re
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from harness import atomic
from harness.atomic import TEMP_GLOB, atomic_write_json, read_json
from harness.errors import InputError
from harness.rrd import RECORDING_GLOB, footer_problem
from harness.spec import RunSpec
from harness.spec import run_id as spec_run_id

RECORDINGS = "recording_files"  # summary.json: {file name: {"bytes", "sha256"}} of each recording file at the run's end
CHECKSUMS = ("metrics_sha256", "summary_sha256", RECORDINGS)  # summary.json's checks of its files: never figures
CLOCKS = ("wall_s", "busy_s")  # summary.json's times of the run (wall clock, CPU time: harness/cputime.py): never figures
NOT_TABULATED = (*CHECKSUMS, "busy_s")  # summary.json's fields no table shows: the checks, and the CPU time `estimate` reads
SPEC, METRICS, SUMMARY, FAILED, CHECKPOINT = "spec.json", "metrics.csv", "summary.json", "failed.json", "checkpoint.pt"
PROGRESS = "progress.json"  # how far a running run is (telemetry.ProgressFile); removed when it ends
LOCK = ".rrlbench.lock"  # DIR/.rrlbench.lock: held (flock) by the one process that runs into the store
REBUILT = "rebuilt"  # DIR/rebuilt/: a store of runs trained again because another run needs their checkpoint
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def budget_column(unit: str) -> str:
    """The metrics.csv column that counts a budget in `unit` (RunSpec.budget's: episodes or steps)."""
    return "episode" if unit == "episodes" else "env_step"


def budget_done(rows: list[dict[str, Any]], unit: str) -> int:
    """The budget units behind a run's metrics rows: its last row's count in `unit` (0 with no rows)."""
    return int(float(rows[-1].get(budget_column(unit)) or 0)) if rows else 0


def file_sha256(path: Path) -> str:
    """A file's SHA-256, read in blocks (a checkpoint a config names may be large)."""
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


_SHA_CACHE: dict[tuple[str, int, int, int], str] = {}  # (path, inode, size, mtime): a recording hashed once per process


def _cached_sha256(path: Path, st: os.stat_result) -> str:
    key = (str(path), st.st_ino, st.st_size, st.st_mtime_ns)
    if key not in _SHA_CACHE:
        _SHA_CACHE[key] = file_sha256(path)
    return _SHA_CACHE[key]


def recording_record(folder: Path) -> dict[str, dict[str, Any]]:
    """What summary.json records of the run's recording files: each one's size and SHA-256."""
    out = {}
    for path in sorted(folder.glob(RECORDING_GLOB)):
        st = path.stat()
        out[path.name] = {"bytes": st.st_size, "sha256": _cached_sha256(path, st)}
    return out


def recording_problem(folder: Path, summary: dict[str, Any]) -> str | None:
    """Why the run's recording files cannot be trusted beside this summary, or None.

    Each file summary.json lists must have its size and SHA-256; none kept at all is fine (a
    committed store keeps no recordings). A run from before the record (no `recording_files`), or a
    file it does not list, is checked for a whole RRD footer."""
    recorded = summary.get(RECORDINGS)
    present = {p.name: p for p in folder.glob(RECORDING_GLOB)}
    if recorded is None:  # not recorded: a run made before summary.json had the record
        listed: dict[str, Any] = {}
    elif not isinstance(recorded, dict) or not all(isinstance(v, dict) for v in recorded.values()):
        return f"summary.json's {RECORDINGS} is malformed"
    else:
        listed = recorded
    if present and (lost := sorted(set(listed) - set(present))):
        return f"{lost[0]} is missing (summary.json records it beside the recording files kept)"
    for name, path in sorted(present.items()):
        if name not in listed:
            if problem := footer_problem(path):
                return problem
            continue
        try:
            st = path.stat()
        except OSError:
            return f"{name} is unreadable"
        if st.st_size != listed[name].get("bytes"):
            return f"{name} is truncated or changed ({st.st_size} bytes, summary.json recorded {listed[name].get('bytes')})"
        if _cached_sha256(path, st) != listed[name].get("sha256"):
            return f"{name} does not match the checksum in summary.json"
    return None


def spec_problem(folder: Path) -> str | None:
    """Why spec.json does not describe the run in this folder, or None: it must be there, name the
    folder's run id and hold the spec whose hash that id carries."""
    doc = read_json(folder / SPEC)
    if not isinstance(doc, dict) or not isinstance(doc.get("spec"), dict):
        return "spec.json is missing or unreadable (its folder was deleted while the run was going?)"
    if doc.get("run_id") != folder.name:
        return "spec.json names another run"
    try:
        rid = spec_run_id(RunSpec(**doc["spec"]))
    except (TypeError, ValueError, InputError):
        return "spec.json's spec is malformed"
    if rid != folder.name:
        return "spec.json's spec does not give its run id (it was edited)"
    return None


def metrics_problem(path: Path, summary: dict[str, Any]) -> str | None:
    """Why metrics.csv cannot be trusted beside this summary, or None.

    The contract: one row per evaluation point, every row complete, the last one at the summary's
    final episode and env step; when the summary carries the file's checksum, it must match.
    """
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error):
        return "metrics.csv is missing or unreadable"
    if len(rows) < 2 or any(len(r) != len(rows[0]) for r in rows):
        return "metrics.csv is truncated or malformed"
    expected = summary.get("metrics_sha256")
    if expected is not None and expected != file_sha256(path):
        return "metrics.csv does not match the checksum in summary.json"
    last = dict(zip(rows[0], rows[-1], strict=True))
    if (last.get("episode"), last.get("env_step")) != (str(summary.get("episodes")), str(summary.get("env_steps"))):
        return "metrics.csv ends before the summary's final evaluation"
    for key, value in summary.items():  # the final figures are the last evaluation's: the same numbers in both files
        if key == "wall_s" or isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if not math.isfinite(value):
            return f"summary.json's {key} is not a finite number"
        if last.get(key, "") != "" and _number(last[key]) != float(value):
            return f"summary.json's {key} ({value}) is not the last row of metrics.csv ({last[key]})"
    return None


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def summary_sha256(summary: dict[str, Any]) -> str:
    """The checksum summary.json carries of itself (every field but this one), so an edited figure shows."""
    canonical = json.dumps({k: v for k, v in summary.items() if k != "summary_sha256"}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


class Store:
    """A results folder: DIR/runs/<run-id>/..., DIR/tables/<experiment>/..., DIR/figures/..."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.runs = self.root / "runs"

    def check_writable(self) -> None:
        """Fail with one sentence, before any run starts, if nothing can be written here."""
        try:
            self.runs.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(prefix=".write-probe.", dir=self.runs)
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            raise InputError(f"results folder {self.root} is not writable ({exc.strerror or exc})") from None

    @contextlib.contextmanager
    def lock(self, what: str) -> Iterator[None]:
        """Hold the store for one writer (a sweep or a run) or refuse in one sentence. The kernel
        drops the lock when its process ends, however it ends, so a killed sweep never blocks the next;
        the file itself only says who holds it."""
        path = self.root / LOCK
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            f = path.open("a+", encoding="utf-8")
        except OSError as exc:
            raise InputError(f"results folder {self.root} cannot be locked ({exc.strerror or exc})") from None
        with f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                f.seek(0)
                holder = f.read().strip() or "another process"
                why = f"in use by another rrlbench process ({holder})"
                raise InputError(f"results folder {self.root} is {why}; wait for it to end or use another --results") from None
            f.seek(0)
            f.truncate()
            f.write(f"pid {os.getpid()}, {what}, since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
            f.flush()
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    def run_dir(self, run_id: str) -> Path:
        # Run ids come from validated names and a hash, but the store never trusts a string with a path.
        if not _SAFE_NAME.match(run_id) or ".." in run_id:
            raise InputError(f"run id {run_id!r} is not a safe folder name")
        return self.runs / run_id

    def verify(self, run_id: str) -> tuple[dict[str, Any] | None, str | None]:
        """(summary, None) for a finished run that can be trusted; (None, why) for one whose files
        are damaged; (None, None) for a run that never finished."""
        folder = self.run_dir(run_id)
        if not (folder / SUMMARY).exists():
            return None, None
        data = read_json(folder / SUMMARY)
        if not isinstance(data, dict) or data.get("run_id") != run_id:
            return None, "summary.json is truncated, unreadable or names another run"
        if "summary_sha256" in data and data["summary_sha256"] != summary_sha256(data):  # runs made before it carry none
            return None, "summary.json does not match its own checksum (it was edited)"
        problem = spec_problem(folder) or metrics_problem(folder / METRICS, data) or recording_problem(folder, data)
        return (None, problem) if problem else (data, None)

    def summary(self, run_id: str) -> dict[str, Any] | None:
        """The run's summary if it finished and its files can be trusted, else None."""
        return self.verify(run_id)[0]

    def is_complete(self, run_id: str) -> bool:
        return self.summary(run_id) is not None

    def begin(self, run_id: str, spec_doc: dict[str, Any], resume: bool = False) -> Path:
        """Start an unfinished run afresh (clearing what an earlier attempt left) or, resuming, keep
        its metrics, checkpoint and recording parts; then write spec.json."""
        folder = self.run_dir(run_id)
        folder.mkdir(parents=True, exist_ok=True)
        stale = [folder / name for name in [FAILED, SUMMARY] + ([] if resume else [METRICS, CHECKPOINT])]
        if not resume:  # a resumed run adds a recording part; a run started afresh records afresh
            stale += list(folder.glob(RECORDING_GLOB))
        for path in stale + list(folder.glob(TEMP_GLOB)):
            path.unlink(missing_ok=True)
        if resume and isinstance(previous := read_json(folder / SPEC), dict):
            spec_doc = {**previous, "resumed": [*previous.get("resumed", []), spec_doc["provenance"]]}
        atomic_write_json(folder / SPEC, spec_doc)
        atomic.hold(folder)  # from here on the run writes into this folder only while it exists
        return folder

    def gone(self, run_id: str) -> str | None:
        """Why a run begun in this process cannot go on writing its folder (deleted or replaced under
        it), or None."""
        if atomic.gone(self.run_dir(run_id)):
            return "its run folder was deleted while it ran (nothing of it is kept; a rerun redoes it)"
        return None

    def finish(self, run_id: str, summary: dict[str, Any]) -> None:
        """Write summary.json (last, marking the run complete), with the checksums of metrics.csv
        and of each recording file; refused (OSError) where the folder is not the one the run began
        in or spec.json does not describe the run."""
        folder = self.run_dir(run_id)
        problem = self.gone(run_id) or spec_problem(folder)
        if problem:
            raise atomic.FolderGone(errno.ENOENT, problem, str(folder))
        doc = {**summary, "metrics_sha256": file_sha256(folder / METRICS), RECORDINGS: recording_record(folder)}
        atomic_write_json(folder / SUMMARY, {**doc, "summary_sha256": summary_sha256(doc)})
        (folder / PROGRESS).unlink(missing_ok=True)
        atomic.release(folder)

    def failure(self, run_id: str) -> dict[str, Any] | None:
        """The error record of a run whose last attempt failed, if any."""
        return read_json(self.run_dir(run_id) / FAILED)

    def fail(self, run_id: str, error: str, trace: str) -> None:
        """Record the failure (not into a folder deleted under its run: FolderGone, an OSError)."""
        folder = self.run_dir(run_id)
        try:
            atomic_write_json(folder / FAILED, {"run_id": run_id, "error": error, "traceback": trace})
            (folder / PROGRESS).unlink(missing_ok=True)
        finally:
            atomic.release(folder)

    def table_dir(self, experiment: str) -> Path:
        if not _SAFE_NAME.match(experiment):
            raise InputError(f"experiment name {experiment!r} is not a safe folder name")
        return self.root / "tables" / experiment
