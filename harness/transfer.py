"""Run folders carried between stores on different machines (a Ray cluster without a shared folder).

A folder travels as a dict of its files' paths, relative to the store (`runs/<run-id>/metrics.csv`,
`rebuilt/runs/<run-id>/checkpoint.pt`), to their bytes. `pack` reads run folders out of a store,
`unpack` writes them into a fresh store of a node's own, and `receive` writes the folders a task sent
back into the driver's store: each staged whole in DIR/.incoming/ and then renamed into place, so a
reader sees the old folder or the new one, never half of one; a complete run already there is kept,
never overwritten.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path, PurePosixPath

from harness.atomic import FILE_MODE, TEMP_GLOB
from harness.store import PROGRESS, REBUILT, Store

Files = dict[str, bytes]  # path relative to the store (posix) -> the file's bytes
INCOMING = ".incoming"  # DIR/.incoming/: folders being written into the store (a killed driver leaves them; never read)
SKIP = (PROGRESS,)  # a finished attempt's progress is stale wherever it lands


def folders(run_ids: Iterable[str]) -> list[str]:
    """The folders of these runs, relative to a store: each run's own and its rebuilt copy."""
    return [f"{base}runs/{rid}" for rid in run_ids for base in ("", f"{REBUILT}/")]


def pack(root: Path, rels: Iterable[str]) -> Files:
    """The files of the run folders `rels` (relative to the store at `root`) that exist, less
    progress files and the temporary files of cut-off writes."""
    out: Files = {}
    for rel in rels:
        folder = root / rel
        if not folder.is_dir():
            continue
        for path in sorted(folder.iterdir()):
            if path.is_file() and not path.is_symlink() and path.name not in SKIP and not path.match(TEMP_GLOB):
                out[f"{rel}/{path.name}"] = path.read_bytes()
    return out


def split(files: Files) -> dict[str, Files]:
    """Files by the run folder they belong to (`runs/<id>` or `rebuilt/runs/<id>`)."""
    out: dict[str, Files] = {}
    for rel, data in files.items():
        parent = str(PurePosixPath(rel).parent)
        out.setdefault(parent, {})[rel] = data
    return out


def _safe(rel: str) -> PurePosixPath:
    """A path a task sent: a file directly in runs/<id>/ or rebuilt/runs/<id>/ of a store, nothing else."""
    path = PurePosixPath(rel)
    parts = path.parts[1:] if path.parts[:1] == (REBUILT,) else path.parts
    if path.is_absolute() or ".." in path.parts or len(parts) != 3 or parts[0] != "runs":
        raise ValueError(f"{rel!r} is not a file of a run folder")
    Store(".").run_dir(parts[1])  # a run id that is a safe folder name (InputError otherwise)
    return path


def _write(folder: Path, files: Files) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        path = folder / PurePosixPath(name).name
        with path.open("wb") as f:
            f.write(data)
            os.fsync(f.fileno())
        os.chmod(path, FILE_MODE)


def unpack(files: Files, root: Path) -> None:
    """Write run folders into a store of this node's own (a fresh temporary folder: no other reader)."""
    for rel, group in split(files).items():
        _write(root / _safe(rel + "/x").parent, group)


def complete(root: Path, rel: str) -> bool:
    """Whether the store at `root` holds run folder `rel` complete (all its files agree)."""
    path = PurePosixPath(rel)
    store = Store(root / REBUILT) if path.parts[0] == REBUILT else Store(root)
    return store.is_complete(path.name)


def receive(files: Files, root: Path) -> list[str]:
    """Write the run folders a task sent back into the driver's store at `root`, each whole or not at
    all; returns a note for each folder left as it was (a complete run is never overwritten)."""
    notes = []
    for rel, group in split(files).items():
        _safe(rel + "/x")
        target = root / rel
        if complete(root, rel):
            notes.append(f"{rel} was already complete in the store: kept it, not the copy the task sent")
            continue
        staging = root / INCOMING
        staging.mkdir(parents=True, exist_ok=True)
        new = Path(tempfile.mkdtemp(prefix=f"{target.name}.", dir=staging))
        old, moved = Path(tempfile.mkdtemp(prefix=f"{target.name}.old.", dir=staging)), False
        try:
            _write(new, group)
            target.parent.mkdir(parents=True, exist_ok=True)
            if target.exists():  # an unfinished or failed attempt: the task began from a copy of it
                os.rename(target, old / "run")
                moved = True
            os.rename(new, target)
        except BaseException:
            if moved and not target.exists():
                os.rename(old / "run", target)
            shutil.rmtree(new, ignore_errors=True)
            raise
        finally:
            if not (old / "run").exists() or target.exists():
                shutil.rmtree(old, ignore_errors=True)
    return notes
