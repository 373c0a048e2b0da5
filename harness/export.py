"""Exporting stored runs to TensorBoard event files or an MLflow file store, offline (docs/export.md).

Both get the same figures under the same names: every numeric metrics.csv column as `eval/NAME`
(`train/NAME` for `train_NAME` and `entropy`, `loss/NAME` for `loss_NAME`) at the run's budget
unit (episode or env step), and the summary's figures as `final/NAME`. The store keeps no start
time, so a run's clock starts at the export's: relative times are the run's own `wall_s`.

Exporting a run again replaces its earlier export in the same folder (nothing is duplicated).
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.errors import InputError
from harness.store import METRICS, SPEC, Store

FORMATS = ("tensorboard", "mlflow")
INSTALL = "pip install 'rrlbench[export]'"
STEP_COLUMNS = ("episode", "env_step", "wall_s")
FINAL_SKIP = ("seed",)  # a summary's numbers that are settings, not results (a param already)
SINGLE_RUNS = "rrlbench"  # the MLflow experiment of runs exported one by one (by run id)
RUN_ID_TAG = "rrlbench.run_id"  # the MLflow tag a re-export finds a run's earlier export by
# No tracking server, no telemetry; MLflow 3 keeps its file store only for those who ask for it.
MLFLOW_ENV = {"MLFLOW_ALLOW_FILE_STORE": "true", "MLFLOW_DISABLE_TELEMETRY": "true", "DO_NOT_TRACK": "true"}


def _dir_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o777 & ~mask


DIR_MODE = _dir_mode()  # mkdtemp makes 0700; an export is as readable as any folder the user makes


@dataclass(frozen=True)
class Point:
    """One figure at one evaluation point."""

    tag: str
    step: int
    wall_s: float
    value: float


@dataclass(frozen=True)
class StoredRun:
    """A complete run as an exporter needs it: spec.json, summary.json and metrics.csv's rows."""

    run_id: str
    doc: dict[str, Any]
    summary: dict[str, Any]
    rows: tuple[dict[str, str], ...]
    profiles: tuple[str, ...] = ()

    @property
    def spec(self) -> dict[str, Any]:
        return self.doc["spec"]

    @property
    def provenance(self) -> dict[str, Any]:
        return self.doc.get("provenance") or {}

    @property
    def step_column(self) -> str:
        """The budget unit: env_step for a step-budget run, episode otherwise."""
        return "env_step" if self.spec.get("steps") is not None else "episode"

    def points(self) -> list[Point]:
        """Every numeric cell of metrics.csv (empty cells left out), row by row."""
        columns = [c for c in (self.rows[0] if self.rows else {}) if c not in STEP_COLUMNS and _numeric(r[c] for r in self.rows)]
        out, wall = [], 0.0
        for row in self.rows:
            if (seconds := _finite(row.get("wall_s", ""))) is not None:  # an empty cell keeps the last point's time
                wall = seconds
            step = int(float(row[self.step_column]))
            out += [Point(tag(c), step, wall, v) for c in columns if (v := _finite(row[c])) is not None]
        return out

    def final(self) -> dict[str, float]:
        """The summary's numeric figures, as `final/NAME`."""
        return {
            f"final/{k}": float(v)
            for k, v in self.summary.items()
            if k not in FINAL_SKIP and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        }

    def final_step(self) -> int:
        return int(self.summary["env_steps" if self.step_column == "env_step" else "episodes"])

    def params(self) -> dict[str, Any]:
        """The spec's settings (config flattened as `config.KEY`), None left out."""
        flat = {k: v for k, v in self.spec.items() if k != "config"}
        flat.update(_flatten(self.spec.get("config") or {}, "config."))
        if self.profiles:
            flat["profile"] = ",".join(self.profiles)
        return {k: v for k, v in flat.items() if v is not None}


def tag(column: str) -> str:
    """A metrics.csv column's name in the export."""
    if column.startswith("train_"):
        return f"train/{column[len('train_') :]}"
    if column.startswith("loss_"):
        return f"loss/{column[len('loss_') :]}"
    return "train/entropy" if column == "entropy" else f"eval/{column}"


def _finite(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def _numeric(cells: Iterator[str]) -> bool:
    """Whether a column holds numbers only (empty cells aside), and at least one: not a stage's name."""
    filled = [c for c in cells if c != ""]
    try:
        return bool([float(c) for c in filled])
    except ValueError:
        return False


def _flatten(config: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, Mapping):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value if isinstance(value, (bool, int, float, str)) or value is None else json.dumps(value)
    return out


def load(folder: Path, profiles: Sequence[str] = ()) -> StoredRun:
    """A run folder of a store, if its run is complete and its files can be trusted."""
    summary, problem = Store(folder.parent.parent).verify(folder.name)
    if summary is None:
        raise InputError(f"run {folder.name} cannot be exported: {problem or 'it is not complete'}")
    doc = json.loads((folder / SPEC).read_text(encoding="utf-8"))
    with (folder / METRICS).open(newline="", encoding="utf-8") as f:
        rows = tuple(csv.DictReader(f))
    return StoredRun(folder.name, doc, summary, rows, tuple(profiles))


def export(
    folders: Sequence[Path], to: str, out: Path, experiment: str = SINGLE_RUNS, profiles: Mapping[str, Sequence[str]] | None = None
) -> list[Path]:
    """Export the runs in `folders` (complete runs of a store) into `out`; the folder of each run's export.

    `experiment`: the MLflow experiment the runs go in; `profiles`: the profiles that name each run id.
    """
    if to not in FORMATS:
        raise InputError(f"unknown export format {to!r}; formats: {', '.join(FORMATS)}")
    if out.exists() and not out.is_dir():
        raise InputError(f"export folder {out} is a file; give a folder")
    runs = [load(f, (profiles or {}).get(f.name, ())) for f in folders]
    start = time.time()
    return to_tensorboard(runs, out, start) if to == "tensorboard" else to_mlflow(runs, out, experiment, start)


def open_command(to: str, out: Path) -> str:
    """How to look at an export."""
    if to == "tensorboard":
        return f"tensorboard --logdir {out}"
    return f"MLFLOW_ALLOW_FILE_STORE=true mlflow ui --backend-store-uri {out.resolve().as_uri()}"


# ---------------------------------------------------------------- TensorBoard


def _markdown(doc: Any) -> str:
    """JSON as a Markdown code block (TensorBoard's text tab renders Markdown)."""
    return "\n".join("    " + line for line in json.dumps(doc, indent=2, sort_keys=True).splitlines())


def to_tensorboard(runs: Sequence[StoredRun], out: Path, start: float) -> list[Path]:
    """One folder per run (OUT/RUN_ID) with one event file: scalars, the spec, provenance and
    summary as text, and the spec's settings as hparams beside the final figures."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ModuleNotFoundError as exc:
        if exc.name != "tensorboard":
            raise
        raise InputError(f"the tensorboard export needs tensorboard: {INSTALL}") from None

    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for run in runs:
        with _replacing(out / run.run_id) as tmp:
            writer = SummaryWriter(log_dir=str(tmp))
            end, step = start + float(run.summary.get("wall_s") or 0.0), run.final_step()
            session_start, session_end = _session(run, start, end)
            try:  # in step order: a reader takes a step that goes back for a restarted run and drops what came after it
                assert writer.file_writer is not None  # made by SummaryWriter's constructor
                writer.file_writer.add_summary(session_start, 0, walltime=start)
                writer.add_text("rrlbench/spec", _markdown(run.spec), 0, walltime=start)
                writer.add_text("rrlbench/provenance", _markdown(run.provenance), 0, walltime=start)
                for p in run.points():
                    writer.add_scalar(p.tag, p.value, p.step, walltime=start + p.wall_s)
                for key, value in run.final().items():
                    writer.add_scalar(key, value, step, walltime=end)
                writer.add_text("rrlbench/summary", _markdown(run.summary), step, walltime=end)
                writer.file_writer.add_summary(session_end, step, walltime=end)
            finally:
                writer.close()
        written.append(out / run.run_id)
    return written


def _session(run: StoredRun, start: float, end: float) -> tuple[Any, Any]:
    """The hparams plugin's session start (the spec's settings) and end summaries. No experiment
    summary: TensorBoard then gathers the settings of every run, and their metrics from its scalars."""
    from tensorboard.compat.proto.summary_pb2 import Summary
    from tensorboard.plugins.hparams import api_pb2, metadata, plugin_data_pb2

    info = plugin_data_pb2.SessionStartInfo(group_name=run.run_id, start_time_secs=start)
    for key, value in run.params().items():
        if isinstance(value, bool):
            info.hparams[key].bool_value = value
        elif isinstance(value, (int, float)):
            info.hparams[key].number_value = value
        else:
            info.hparams[key].string_value = str(value)
    ended = plugin_data_pb2.SessionEndInfo(status=api_pb2.STATUS_SUCCESS, end_time_secs=end)
    started_data = plugin_data_pb2.HParamsPluginData(session_start_info=info)
    ended_data = plugin_data_pb2.HParamsPluginData(session_end_info=ended)
    return (
        Summary(value=[Summary.Value(tag=metadata.SESSION_START_INFO_TAG, metadata=metadata.create_summary_metadata(started_data))]),
        Summary(value=[Summary.Value(tag=metadata.SESSION_END_INFO_TAG, metadata=metadata.create_summary_metadata(ended_data))]),
    )


@contextlib.contextmanager
def _replacing(target: Path) -> Iterator[Path]:
    """A fresh folder beside `target` to fill; it then takes `target`'s place (the old one removed).
    A failure leaves `target` as it was; what a killed export left beside it goes now."""
    for stale in target.parent.glob(f".{target.name}.*.tmp*"):
        shutil.rmtree(stale, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        yield tmp
        os.chmod(tmp, DIR_MODE)
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp-old", dir=target.parent))
            os.replace(target, old / target.name)
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# ---------------------------------------------------------------- MLflow


def _batches(items: list[Any], size: int) -> Iterator[list[Any]]:
    for i in range(0, len(items), size):
        yield items[i : i + size]


def _tags(run: StoredRun) -> dict[str, str]:
    prov = run.provenance
    tags = {
        RUN_ID_TAG: run.run_id,
        "mlflow.source.git.commit": prov.get("git_commit"),
        "git_dirty": prov.get("git_dirty"),
        "python": prov.get("python"),
        "cpu": prov.get("cpu"),
        "cpu_count": prov.get("cpu_count"),
        "platform": prov.get("platform"),
        "device": run.doc.get("device"),
        "rrlbench.profile": ",".join(run.profiles) or None,
        "metrics_sha256": run.summary.get("metrics_sha256"),
        "summary_sha256": run.summary.get("summary_sha256"),
        **{f"package.{name}": v for name, v in (prov.get("packages") or {}).items()},
    }
    if run.doc.get("resumed"):
        tags["resumed"] = json.dumps(run.doc["resumed"], sort_keys=True)[:8000]
    return {k: str(v) for k, v in tags.items() if v is not None}


def to_mlflow(runs: Sequence[StoredRun], out: Path, experiment: str, start: float) -> list[Path]:
    """An MLflow file store at OUT: experiment `experiment`, one MLflow run per run (named by its
    run id) with params, metric histories, the final figures and provenance tags. A run exported
    before is deleted from the store once its new export is written."""
    os.environ.update(MLFLOW_ENV)
    try:
        from mlflow import MlflowClient
        from mlflow.entities import Metric, Param, ViewType
    except ModuleNotFoundError as exc:
        if exc.name != "mlflow":
            raise
        raise InputError(f"the mlflow export needs mlflow-skinny: {INSTALL}") from None

    out.mkdir(parents=True, exist_ok=True)
    client = MlflowClient(tracking_uri=out.resolve().as_uri())
    found = client.get_experiment_by_name(experiment)
    if found is None:
        experiment_id = client.create_experiment(experiment)
    else:
        experiment_id = found.experiment_id
        if found.lifecycle_stage == "deleted":
            client.restore_experiment(experiment_id)
    earlier: dict[str, list[str]] = {}
    for found_run in client.search_runs([experiment_id], run_view_type=ViewType.ALL, max_results=50000):
        earlier.setdefault(found_run.data.tags.get(RUN_ID_TAG, ""), []).append(found_run.info.run_id)
    ms = int(start * 1000)
    written = []
    for run in runs:
        created = client.create_run(experiment_id, start_time=ms, tags=_tags(run), run_name=run.run_id)
        rid = created.info.run_id
        params = [Param(k, v if isinstance(v, str) else json.dumps(v)) for k, v in run.params().items()]
        metrics = [Metric(p.tag, p.value, ms + round(p.wall_s * 1000), p.step) for p in run.points()]
        end = ms + round(float(run.summary.get("wall_s") or 0.0) * 1000)
        metrics += [Metric(k, v, end, run.final_step()) for k, v in run.final().items()]
        for batch in _batches(params, 100):
            client.log_batch(rid, params=batch)
        for batch in _batches(metrics, 1000):
            client.log_batch(rid, metrics=batch)
        client.set_terminated(rid, "FINISHED", end_time=end)
        for old in earlier.get(run.run_id, []):
            client.delete_run(old)
            shutil.rmtree(out / experiment_id / old, ignore_errors=True)  # the file store keeps deleted runs until `mlflow gc`
        written.append(out / experiment_id / rid)
    return written
