"""Checkpoint files: written atomically, read back with `weights_only=True`, errors in one sentence.

A checkpoint is a dict of plain values and tensors (state dicts, counters, RNG states), never a
pickled object, so loading one can never run code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from harness.atomic import atomic_write
from harness.errors import InputError
from harness.store import CHECKPOINT  # noqa: F401  (a run's latest resumable state, in its run folder)


def save(path: Path, data: dict[str, Any]) -> None:
    atomic_write(path, lambda tmp: torch.save(data, tmp))


def load(path: str | Path) -> dict[str, Any]:
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise InputError(f"checkpoint {path} does not exist") from None
    except Exception as exc:  # truncated, corrupted or not a torch file at all
        raise InputError(f"checkpoint {path} cannot be read as a torch checkpoint ({type(exc).__name__})") from None
    if not isinstance(data, dict):
        raise InputError(f"checkpoint {path} does not hold a dict of states")
    return data
