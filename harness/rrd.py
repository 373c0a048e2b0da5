"""A run's recording files on disk: which they are, whether one is whole, bounded flushes, sealing.

Rerun's file writer is a thread of its own; when a write fails (a full disk) it dies, and the
stream's `flush` would then wait for ever (and so would its `disconnect`, a swap of its sink, its
garbage collection and Rerun's at-exit shutdown: such a stream is abandoned, `abandon`). Every
flush here is bounded: one not done within FLUSH_WAIT_S has a probe write into the run folder say
why, and after FLUSH_LIMIT_S it fails whatever the probe says. A recording that cannot be written
fails its run with one sentence (`RecordingError`). Rerun is imported inside functions only: the
store reads footers without it.
"""

from __future__ import annotations

import errno
import os
import struct
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

RECORDING = "recording.rrd"  # the first attempt's file; a resumed run adds recording-2.rrd, ...
RECORDING_GLOB = "recording*.rrd"
FLUSH_WAIT_S = 1.0  # a flush not done in this long has the disk probed
FLUSH_LIMIT_S = 120.0  # and one not done in this long fails the run, whatever the probe says
FULL_CHECK_BYTES = 64 << 20  # a finished recording up to this size is also read back whole (cheap: the footer's manifest)
# The RRD stream footer's last 32 bytes (rerun-sdk 0.41): footer start, footer length, crc, b"RRF2", b"FOOT", version.
TRAILER = struct.Struct("<QQI4s4sI")


class RecordingError(OSError):
    """The run's recording cannot be written; its message is one sentence, the run's error."""


def recording_files(run_dir: Path) -> list[Path]:
    """A run's recording files in the order they were written (a resumed run adds parts)."""
    parts = sorted(run_dir.glob("recording-*.rrd"), key=lambda p: int(p.stem.split("-")[1]) if p.stem.split("-")[1].isdigit() else 0)
    return [p for p in [run_dir / RECORDING, *parts] if p.exists()]


def footer_problem(path: Path) -> str | None:
    """Why a recording file does not end in a whole footer (cut off: `rerun rrd verify` says
    "Missing RRD footer"), or None; reads its last 32 bytes only."""
    try:
        with path.open("rb") as f:
            size = f.seek(0, os.SEEK_END)
            if size < TRAILER.size:
                return f"{path.name} is truncated (it has no RRD footer)"
            f.seek(size - TRAILER.size)
            start, length, _crc, fourcc, ident, _version = TRAILER.unpack(f.read(TRAILER.size))
    except OSError:
        return f"{path.name} is missing or unreadable"
    if (fourcc, ident) != (b"RRF2", b"FOOT") or start + length + TRAILER.size != size:
        return f"{path.name} is truncated (it has no RRD footer)"
    return None


def finished_problem(path: Path) -> str | None:
    """Why a recording just closed is not whole, as the run's one sentence, or None: its footer,
    and up to FULL_CHECK_BYTES the whole file read back as `rerun rrd verify` reads it."""
    problem = footer_problem(path)
    if problem is None and path.stat().st_size <= FULL_CHECK_BYTES:
        from rerun.chunk import RrdReader

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                RrdReader(path).store()
            except (ValueError, OSError, RuntimeError):
                problem = f"{path.name} does not read back"
    if problem is None:
        return None
    return disk_problem(path.parent) or f"the recording could not be finished ({problem})"


def disk_problem(folder: Path) -> str | None:
    """Why nothing can be written into `folder` now (a probe write, fsynced, then removed), as the
    run's one sentence, or None."""
    try:
        fd, name = tempfile.mkstemp(prefix=".write-probe.", suffix=".tmp", dir=folder)
        try:
            data = memoryview(bytes(1 << 16))
            while data:  # a short write (the last few blocks free) goes on until the disk refuses
                data = data[os.write(fd, data) :]
            os.fsync(fd)
        finally:
            os.close(fd)
            os.unlink(name)
    except OSError as exc:
        if exc.errno == errno.ENOSPC:
            return "no space left on device while writing the recording"
        return f"{(exc.strerror or str(exc)).lower()} while writing the recording"
    return None


def bounded_flush(stream: Any, folder: Path) -> str | None:
    """Flush a `rr.RecordingStream` that saves into `folder`: None once everything logged is in the
    file; else why it cannot be (the disk probed after each FLUSH_WAIT_S, FLUSH_LIMIT_S at most)."""
    deadline = time.monotonic() + FLUSH_LIMIT_S
    while True:
        try:
            stream.flush(timeout_sec=FLUSH_WAIT_S)
            return None
        except RuntimeError:  # "Flush timed out": a slow disk, or a file writer that died
            why = disk_problem(folder)
            if why is not None:
                return why
            if time.monotonic() >= deadline:
                return f"the recording could not be written (Rerun's file writer did not finish in {FLUSH_LIMIT_S:.0f} s)"


def abandon(stream: Any) -> None:
    """Leave a stream whose file writer died for good: its flush, disconnect, the swap of its sink,
    its garbage collection and Rerun's own at-exit shutdown would each wait for ever. It is kept
    alive to the end of the process (never collected) and Rerun's at-exit flush is unregistered
    (the harness closes every healthy recording itself)."""
    import ctypes

    import rerun as rr

    rr.unregister_shutdown()
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(stream))


def seal(path: Path, application_id: str, recording_id: str) -> None:
    """Give a killed attempt's recording the footer it never wrote (`rerun rrd verify` wants one):
    its chunks, all readable up to the last flush, are rewritten to a new file that replaces it.
    An unreadable file is left as it is."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # rerun warns about the missing footer we are here to add
        try:
            RrdReader(path).store()  # needs the footer's manifest
            return
        except (ValueError, OSError, RuntimeError):
            pass
        tmp = path.with_name(f".{path.name}.sealing.tmp")
        try:
            RrdReader(path).stream().write_rrd(tmp, application_id=application_id, recording_id=recording_id)
            os.replace(tmp, path)
        except (ValueError, OSError, RuntimeError):
            tmp.unlink(missing_ok=True)
