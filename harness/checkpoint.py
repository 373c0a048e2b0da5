"""Checkpoint files: written atomically, read back with `weights_only=True`, errors in one sentence.

A checkpoint is a dict of plain values and tensors (state dicts, counters, RNG states), never a
pickled object, so loading one can never run code.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import torch

from harness.atomic import atomic_write
from harness.errors import InputError
from harness.store import CHECKPOINT  # noqa: F401  (a run's latest resumable state, in its run folder)


def save(path: Path, data: dict[str, Any]) -> None:
    atomic_write(path, lambda tmp: torch.save(data, tmp))


MAX_UNPACKED = 1 << 30  # bytes a checkpoint may unpack to: ours are megabytes; more is damage or a zip bomb


def load(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if path.exists() and not path.is_file():
        raise InputError(f"checkpoint {path} is not a regular file")
    if zipfile.is_zipfile(path):
        try:
            with zipfile.ZipFile(path) as zf:
                unpacked = sum(info.file_size for info in zf.infolist())
        except (zipfile.BadZipFile, OSError):
            unpacked = 0  # torch.load says what is wrong with it
        if unpacked > MAX_UNPACKED:
            raise InputError(
                f"checkpoint {path} unpacks to {unpacked >> 20} MiB, more than the {MAX_UNPACKED >> 20} MiB a checkpoint may hold"
            )
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise InputError(f"checkpoint {path} does not exist") from None
    except Exception as exc:  # truncated, corrupted or not a torch file at all
        raise InputError(f"checkpoint {path} cannot be read as a torch checkpoint ({type(exc).__name__})") from None
    if not isinstance(data, dict):
        raise InputError(f"checkpoint {path} does not hold a dict of states")
    return data
