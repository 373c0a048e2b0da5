"""The results folder (DESIGN.md section 4): run folders, atomic writes, reading runs back.

Every file is written to a temporary name in its own folder and renamed into place, so a reader
never sees half a file. `summary.json` is written last: a run folder without it is unfinished.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any

from harness.errors import InputError

SPEC, METRICS, SUMMARY, FAILED = "spec.json", "metrics.csv", "summary.json", "failed.json"
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def _read_json(path: Path) -> Any | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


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

    def run_dir(self, run_id: str) -> Path:
        # Run ids come from validated names and a hash, but the store never trusts a string with a path.
        if not _SAFE_NAME.match(run_id) or ".." in run_id:
            raise InputError(f"run id {run_id!r} is not a safe folder name")
        return self.runs / run_id

    def summary(self, run_id: str) -> dict[str, Any] | None:
        """The run's summary if it finished (a readable summary.json naming this run), else None."""
        data = _read_json(self.run_dir(run_id) / SUMMARY)
        return data if isinstance(data, dict) and data.get("run_id") == run_id else None

    def is_complete(self, run_id: str) -> bool:
        return self.summary(run_id) is not None

    def begin(self, run_id: str, spec_doc: dict[str, Any]) -> Path:
        """Start (or restart) an unfinished run: clear what a previous attempt left, write spec.json."""
        folder = self.run_dir(run_id)
        folder.mkdir(parents=True, exist_ok=True)
        for name in (METRICS, FAILED, SUMMARY):
            (folder / name).unlink(missing_ok=True)
        atomic_write_json(folder / SPEC, spec_doc)
        return folder

    def finish(self, run_id: str, summary: dict[str, Any]) -> None:
        atomic_write_json(self.run_dir(run_id) / SUMMARY, summary)

    def fail(self, run_id: str, error: str, trace: str) -> None:
        atomic_write_json(self.run_dir(run_id) / FAILED, {"run_id": run_id, "error": error, "traceback": trace})

    def table_dir(self, experiment: str) -> Path:
        if not _SAFE_NAME.match(experiment):
            raise InputError(f"experiment name {experiment!r} is not a safe folder name")
        return self.root / "tables" / experiment
