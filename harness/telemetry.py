"""One logger for a run: metric rows (`metrics.csv`) and its Rerun recording (`recording.rrd`).

`MetricsLog` rewrites the whole (small) metrics.csv atomically at every evaluation point, so every
version on disk is complete and columns may appear as a plugin adds them; the resume logic counts
its rows. `Recording` is the run's own `rr.RecordingStream` (runs can share a process, so never
the global stream) writing to a file, no viewer needed: every metric row as time series, and at
evaluation points a few rollouts that a plugin records step by step through `Rollout`.

Timelines: `episode` and `env_step` (training progress, on metrics and rollouts alike),
`rollout_step` (the step within a rollout) and `rollout_frame` (every recorded rollout step of
the run one after another, so that the viewer can play the sampled rollouts in order).

No write to the recording blocks for ever: every flush is bounded (harness/rrd.py), and a recording
that cannot be written fails the run with one sentence (`RecordingError`).
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import numbers
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harness.atomic import atomic_write_text
from harness.blueprint import blueprint
from harness.errors import InputError
from harness.rrd import RECORDING, RecordingError, abandon, bounded_flush, finished_problem, recording_files, seal

__all__ = ["RECORDING", "RecordingError", "recording_files"]  # re-exported: the recording's file names and its error

LEADING = ("episode", "env_step", "wall_s")


class NonFinite(ValueError):
    """A figure or loss of a run went NaN or infinite: the run fails with this reason."""


class MetricsLog:
    def __init__(self, path: Path, keep_rows: int = 0, elapsed: float = 0.0) -> None:
        """A fresh log, or (resuming) the first `keep_rows` rows already in `path`, with the clock
        starting at `elapsed` seconds."""
        self.path = path
        self.rows: list[dict[str, Any]] = []
        self.columns: list[str] = list(LEADING)
        if keep_rows:
            with path.open(newline="") as f:
                reader = csv.DictReader(f)
                self.columns = list(reader.fieldnames or LEADING)
                self.rows = list(itertools.islice(reader, keep_rows))
            if len(self.rows) != keep_rows:
                raise ValueError(f"{path} has {len(self.rows)} rows, its checkpoint counted {keep_rows}")
        self.start = time.perf_counter() - elapsed

    def elapsed(self) -> float:
        return round(time.perf_counter() - self.start, 3)

    def log(self, row: dict[str, Any]) -> None:
        row = dict(row)
        row.setdefault("wall_s", self.elapsed())
        missing = [c for c in ("episode", "env_step") if c not in row]
        if missing:
            raise ValueError(f"a metrics row needs {missing}")
        bad = [k for k, v in row.items() if isinstance(v, numbers.Real) and not isinstance(v, bool) and not math.isfinite(float(v))]
        if bad:  # a diverged run fails with this reason rather than being stored as complete
            raise NonFinite(f"the metrics row at episode {row['episode']} has non-finite {', '.join(f'{k}={row[k]}' for k in bad)}")
        self.columns += [k for k in row if k not in self.columns]
        self.rows.append(row)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=self.columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write_text(self.path, buf.getvalue())


# ---------------------------------------------------------------- options


@dataclass(frozen=True)
class RecordOptions:
    """How much a run records. A harness-level run option, like `--device`: recording never changes
    what is learned, so it is not part of the spec or its run id (`--set record_rollouts=0` on a
    finished spec finds it complete)."""

    record: bool = True  # False: no recording.rrd at all (metrics.csv as always)
    rollouts: int = 3  # evaluation episodes recorded at each recorded evaluation point; 0: curves only
    every: int = 1  # record rollouts at every K-th evaluation point (1: all of them)

    def as_dict(self) -> dict[str, Any]:
        return {"record": self.record, "record_rollouts": self.rollouts, "record_every": self.every}


OPTION_KEYS = ("record", "record_rollouts", "record_every")


def split_options(sets: dict[str, str]) -> tuple[dict[str, str], RecordOptions]:
    """Take the harness's recording keys out of `--set` pairs; the rest are algorithm config."""
    from harness.spec import coerce

    config = {k: v for k, v in sets.items() if k not in OPTION_KEYS}
    record = coerce("record", bool, sets.get("record", True), "the harness")
    rollouts = coerce("record_rollouts", int, sets.get("record_rollouts", RecordOptions.rollouts), "the harness")
    every = coerce("record_every", int, sets.get("record_every", RecordOptions.every), "the harness")
    if rollouts < 0 or every <= 0:
        raise InputError(f"record_rollouts must be >= 0 and record_every positive, got {rollouts} and {every}")
    return config, RecordOptions(record, rollouts, every)


# ---------------------------------------------------------------- rollouts

CHUNK_STEPS = 256  # buffered per-step values are sent at least this often (long rollouts, crashes)
PALETTE = {"gripper": (31, 119, 180), "block": (255, 127, 14), "goal": (44, 160, 44)}


class NullRollout:
    """What `ctx.rollout(...)` returns when this episode is not recorded: every call does nothing."""

    active = False
    slot = -1

    def __enter__(self) -> NullRollout:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def next(self) -> None: ...
    def scalar(self, name: str, value: float) -> None: ...
    def scalars(self, name: str, values: Sequence[float], names: Sequence[str] | None = None) -> None: ...
    def point3d(self, name: str, xyz: Sequence[float], radius: float = 0.02, path: bool = True) -> None: ...
    def state(self, name: str, value: str) -> None: ...
    def text(self, name: str, value: str) -> None: ...
    def image(self, name: str, pixels: np.ndarray, jpeg_quality: int | None = None) -> None: ...
    def image_stack(self, name: str, frames: np.ndarray, jpeg_quality: int | None = None) -> None: ...
    def outcome(self, **values: float) -> None: ...
    def static(self, path: str, archetype: Any) -> None: ...
    def close(self) -> None: ...


NULL_ROLLOUT = NullRollout()


@dataclass
class _Series:
    kind: str  # "scalar", "scalars", "point", "state", "text"
    steps: list[int] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)
    last: Any = None  # for states: log changes only


class Rollout:
    """One recorded rollout at the current evaluation point, step by step.

    Call the helpers for the values of the current step, then `next()` to end the step. Per-step
    values are buffered and sent as columns (one call per entity, not per step: cheap), at the
    latest every CHUNK_STEPS steps and when the rollout closes, also when it closes by an
    exception. Images go out as they come (they are large). Entities: `point3d` under
    `/world/r<slot>/`, everything else under `/rollouts/r<slot>/`.
    """

    active = True

    def __init__(self, recording: Recording, slot: int, episode: int, env_step: int, note: str) -> None:
        self.recording, self.slot = recording, slot
        self.episode, self.env_step = int(episode), int(env_step)
        self.frame0 = recording.frame
        self.t = 0
        self.series: dict[str, _Series] = {}
        self.paths: dict[str, list[np.ndarray]] = {}
        self.sent_to = 0  # steps before this were sent
        self.closed = False
        if note:
            self.text("info", f"evaluation at episode {self.episode}, env step {self.env_step}: {note}")

    def __enter__(self) -> Rollout:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- per-step values

    def _add(self, path: str, kind: str, value: Any) -> None:
        s = self.series.setdefault(path, _Series(kind))
        s.steps.append(self.t)
        s.values.append(value)

    def _entity(self, name: str) -> str:
        return f"rollouts/r{self.slot}/{name}"

    def next(self) -> None:
        """End the current step."""
        self.t += 1
        if self.t - self.sent_to >= CHUNK_STEPS:
            self._send()

    def scalar(self, name: str, value: float) -> None:
        self._add(self._entity(name), "scalar", float(value))

    def scalars(self, name: str, values: Sequence[float], names: Sequence[str] | None = None) -> None:
        """Several series on one entity (e.g. the action's components), named once."""
        path = self._entity(name)
        if names is not None and path not in self.recording.static_paths:
            import rerun as rr

            self.recording.static(path, rr.SeriesLines(names=list(names)))
        self._add(path, "scalars", np.asarray(values, dtype=np.float64))

    def point3d(self, name: str, xyz: Sequence[float], radius: float = 0.02, path: bool = True) -> None:
        """A 3D point this step; with `path`, its whole trajectory as `<name>_path`, shown from the
        rollout's first step on."""
        entity = f"world/r{self.slot}/{name}"
        self._add(entity, "point", (np.asarray(xyz, dtype=np.float32), radius))
        if path:
            self.paths.setdefault(f"{entity}_path", []).append(np.asarray(xyz, dtype=np.float32))

    def state(self, name: str, value: str) -> None:
        """A discrete state (e.g. the active behaviour); logged where it changes."""
        path = self._entity(name)
        s = self.series.setdefault(path, _Series("state"))
        if s.last != value:
            s.last = value
            s.steps.append(self.t)
            s.values.append(str(value))

    def text(self, name: str, value: str) -> None:
        self._add(self._entity(name), "text", str(value))

    def image(self, name: str, pixels: np.ndarray, jpeg_quality: int | None = None) -> None:
        """An image this step (H x W grey or H x W x 3 RGB, uint8), JPEG-compressed if asked."""
        import rerun as rr

        start = time.perf_counter()
        image = rr.Image(pixels)
        self.recording.log_at(self._entity(name), image.compress(jpeg_quality) if jpeg_quality else image, self._times_now())
        self.recording.busy_s += time.perf_counter() - start

    def image_stack(self, name: str, frames: np.ndarray, jpeg_quality: int | None = None) -> None:
        """A stack of grey frames (N x H x W, e.g. the 4 x 84 x 84 the agent saw), side by side."""
        self.image(name, np.concatenate(list(np.asarray(frames)), axis=1), jpeg_quality)

    def outcome(self, **values: float) -> None:
        """Figures of the whole rollout (success, return), at its last step."""
        for name, value in values.items():
            self._add(self._entity(name), "scalar", float(value))

    def static(self, path: str, archetype: Any) -> None:
        """Scene data that never changes (the table): logged once per run."""
        self.recording.static(path, archetype)

    # -- sending

    def _times_now(self) -> dict[str, int]:
        return {"episode": self.episode, "env_step": self.env_step, "rollout_step": self.t, "rollout_frame": self.frame0 + self.t}

    def _indexes(self, steps: Sequence[int]) -> list[Any]:
        import rerun as rr

        t = np.asarray(steps, dtype=np.int64)
        return [
            rr.TimeColumn("episode", sequence=np.full(len(t), self.episode, dtype=np.int64)),
            rr.TimeColumn("env_step", sequence=np.full(len(t), self.env_step, dtype=np.int64)),
            rr.TimeColumn("rollout_step", sequence=t),
            rr.TimeColumn("rollout_frame", sequence=t + self.frame0),
        ]

    def _send(self) -> None:
        import rerun as rr

        start = time.perf_counter()
        for path, s in self.series.items():
            if not s.steps:
                continue
            if s.kind == "point":
                color = PALETTE.get(path.rsplit("/", 1)[1], (200, 200, 200))
                positions, radii = np.stack([v[0] for v in s.values]), [v[1] for v in s.values]
                columns = rr.Points3D.columns(positions=positions, radii=radii, colors=[color] * len(radii))
            elif s.kind == "scalar":
                columns = rr.Scalars.columns(scalars=np.asarray(s.values, dtype=np.float64))
            elif s.kind == "scalars":
                columns = rr.Scalars.columns(scalars=np.stack(s.values)).partition([len(v) for v in s.values])
            elif s.kind == "state":
                columns = rr.StateChange.columns(state=s.values)
            else:
                columns = rr.TextLog.columns(text=s.values)
            self.recording.stream.send_columns(path, indexes=self._indexes(s.steps), columns=columns)
            s.steps, s.values = [], []
        self.sent_to = self.t
        self.recording.busy_s += time.perf_counter() - start

    def close(self) -> None:
        """Send what is buffered and the trajectories; the run's frame counter moves past this rollout."""
        if self.closed:
            return
        self.closed = True
        import rerun as rr

        self._send()
        start = time.perf_counter()
        for path, points in self.paths.items():
            name = path.rsplit("/", 1)[1].removesuffix("_path")
            color = PALETTE.get(name, (200, 200, 200))
            strip = rr.LineStrips3D([np.stack(points)], radii=0.004, colors=[color])
            self.recording.log_at(path, strip, {**self._times_now(), "rollout_step": 0, "rollout_frame": self.frame0})
        self.recording.frame = self.frame0 + self.t + 1  # the outcome sits at step t, after the last next()
        self.recording.open_rollout = None
        self.recording.flush()  # a rollout's frames are the bulk of a recording: a full disk shows here first
        self.recording.busy_s += time.perf_counter() - start


# ---------------------------------------------------------------- the run's recording


class Recording:
    """The run's Rerun recording: one `rr.RecordingStream` writing to a file in the run folder.

    Its recording id is the run id, so the parts of a resumed run open as one recording; its
    application id names the env family, whose blueprint it carries.
    """

    def __init__(
        self, run_dir: Path, run_id: str, env: str, options: RecordOptions, frame: int = 0, states: tuple[str, ...] = ("behaviour",)
    ) -> None:
        import rerun as rr

        start = time.perf_counter()
        self.options = options
        self.frame = frame  # rollout_frame of the next recorded step; carried over by checkpoints
        self.static_paths: set[str] = set()
        self.open_rollout: Rollout | None = None
        self.error = ""  # why the recording cannot be written, once a flush found it out
        existing = recording_files(run_dir)
        for part in existing:  # parts of earlier attempts of this run (it is resuming)
            seal(part, f"rrlbench-{env}", run_id)
        self.path = run_dir / (RECORDING if not existing else f"recording-{len(existing) + 1}.rrd")
        self.stream = rr.RecordingStream(f"rrlbench-{env}", recording_id=run_id, send_properties=True)
        self.stream.save(self.path, default_blueprint=blueprint(env, options.rollouts, states))
        self.stream.send_recording_name(run_id)
        self.static("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
        self.busy_s = time.perf_counter() - start  # time spent in this logger: the benchmark's direct measure of its cost

    def static(self, path: str, archetype: Any) -> None:
        if path not in self.static_paths:
            self.static_paths.add(path)
            self.stream.log(path, archetype, static=True)

    def log_at(self, path: str, archetype: Any, times: dict[str, int]) -> None:
        self.stream.reset_time()
        for timeline, value in times.items():
            self.stream.set_time(timeline, sequence=value)
        self.stream.log(path, archetype)

    def row(self, row: dict[str, Any]) -> None:
        """A metrics row: every number as a point of its series at (episode, env_step), text (the
        stage) as a log line; then the file is flushed, so a killed run keeps every evaluation point."""
        import rerun as rr

        start = time.perf_counter()
        times = {"episode": int(row["episode"]), "env_step": int(row["env_step"]), "rollout_frame": self.frame}
        for key, value in row.items():
            if key in ("episode", "env_step") or value is None or value == "":
                continue
            if isinstance(value, numbers.Real) and math.isfinite(value):  # bools and numpy numbers too
                self.log_at(f"metrics/{key}", rr.Scalars(float(value)), times)
            elif isinstance(value, str):
                self.log_at(f"metrics/{key}", rr.TextLog(f"{key}: {value}"), times)
        self.flush()
        self.busy_s += time.perf_counter() - start

    def flush(self) -> None:
        """Wait until everything logged is in the file (bounded: harness/rrd.py); RecordingError where
        it cannot be written, and from then on at every call (nothing more goes to the file)."""
        if self.error:
            raise RecordingError(self.error)
        why = bounded_flush(self.stream, self.path.parent)
        if why:
            self.error, self.open_rollout = why, None
            abandon(self.stream)  # nothing more is sent: the dead writer would make every call wait for ever
            raise RecordingError(why)

    def rollout(self, slot: int, point: int, episode: int, env_step: int, note: str = "") -> Rollout | NullRollout:
        """A recorder for evaluation episode `slot` of evaluation point `point` (0-based), or the
        null recorder where the options say not to record it."""
        if slot >= self.options.rollouts or point % self.options.every:
            return NULL_ROLLOUT
        if self.open_rollout is not None:
            self.open_rollout.close()
        self.open_rollout = Rollout(self, slot, episode, env_step, note)
        return self.open_rollout

    def close(self) -> None:
        """Send what is left and write the file's footer (a run that raised ends here too); then
        check that the file is whole (harness/rrd.py): RecordingError if not."""
        if self.error:
            raise RecordingError(self.error)
        if self.open_rollout is not None:
            self.open_rollout.close()
        start = time.perf_counter()
        self.flush()
        self.stream.disconnect()
        self.error = finished_problem(self.path) or ""
        self.busy_s += time.perf_counter() - start
        if self.error:
            raise RecordingError(self.error)
