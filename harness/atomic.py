"""The one way the harness writes a file: to a unique temporary name beside it, then renamed into place.

A reader (or a process killed mid-write) never sees half a file: the path holds the old version
or the new one. The temporary name is unique per call, so two writers of one path never share it.
A folder can be held (a run's folder while it runs, `hold`): writes into it then go only into that
very folder, and raise `FolderGone` once it is deleted or replaced, instead of creating it again.
"""

from __future__ import annotations

import errno
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

TEMP_GLOB = ".*.tmp*"  # what a write cut off by a kill leaves beside its file (atomic_write's names, telemetry's .sealing.tmp)


def _file_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


FILE_MODE = _file_mode()


class FolderGone(FileNotFoundError):
    """A write into a held folder that was deleted or replaced since it was held."""


_HELD: dict[str, tuple[int, int]] = {}  # absolute folder -> (device, inode) of the folder that was held


def hold(folder: Path) -> None:
    """From now on, writes into `folder` (the folder itself, not below it) go only into the folder
    that exists now; once it is deleted or replaced, they raise FolderGone (a run's files never land
    in a folder created again under it)."""
    st = os.stat(folder)
    _HELD[os.path.abspath(folder)] = (st.st_dev, st.st_ino)


def release(folder: Path) -> None:
    _HELD.pop(os.path.abspath(folder), None)


def gone(folder: Path) -> bool:
    """Whether `folder` is held and the folder held is no longer there (deleted, or another in its place)."""
    held = _HELD.get(os.path.abspath(folder))
    if held is None:
        return False
    try:
        st = os.stat(folder)
    except OSError:
        return True
    return (st.st_dev, st.st_ino) != held


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """`write(tmp)` fills a fresh temporary file beside `path`; it then replaces `path` at once.
    The temporary file keeps `path`'s suffix, for writers that read the format from it (savefig).
    The folder is created if need be, unless it is held (`hold`)."""
    if os.path.abspath(path.parent) in _HELD:
        if gone(path.parent):
            raise FolderGone(errno.ENOENT, "the folder was deleted while its run was going", str(path.parent))
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        os.chmod(tmp, FILE_MODE)  # mkstemp makes 0600; a store's files are as readable as any file the user makes
        with tmp.open("rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    def write(tmp: Path) -> None:
        with tmp.open("w", encoding="utf-8", newline="") as f:
            f.write(text)

    atomic_write(path, write)


def atomic_write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n")  # NaN/Infinity are not JSON


def read_json(path: Path) -> Any | None:
    """A JSON file's content, or None where it is missing or unreadable."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
