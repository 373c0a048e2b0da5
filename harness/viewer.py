"""`rrlbench view`: a run's recordings, or an experiment's, opened in the Rerun viewer."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

from harness.errors import InputError
from harness.results import target_runs
from harness.store import Store
from harness.telemetry import recording_files


def viewer_command() -> list[str]:
    """The Rerun viewer: $RRLBENCH_VIEWER if set (a command line), else the `rerun` beside this Python."""
    if custom := os.environ.get("RRLBENCH_VIEWER"):
        return shlex.split(custom)
    beside = Path(sys.executable).parent / "rerun"
    found = str(beside) if beside.exists() else shutil.which("rerun")
    if not found:
        raise InputError("the Rerun viewer is not installed (pip install rerun-sdk); --no-spawn prints the recordings' paths")
    return [found]


def view(store: Store, target: str, profile: str | None, seeds: int | None, no_spawn: bool) -> str:
    """Open the recordings of a run, or of an experiment's stored runs, in the viewer (or, `no_spawn`,
    list their paths); returns the line to print. A run without a recording gets a note on stderr; a
    damaged one (harness/store.py: a truncated recording, say) is not opened."""
    is_run, runs = target_runs(target, store, profile, seeds)
    damaged = {rid: why for rid in runs if (why := store.verify(rid)[1])}
    if is_run and damaged:
        raise InputError(f"run {target} is damaged ({damaged[target]}); rerun its command to redo it")
    for rid, why in damaged.items():
        print(f"note: {rid}: damaged ({why}); not opened", file=sys.stderr)
    runs = {rid: p for rid, p in runs.items() if rid not in damaged}
    files = {rid: recording_files(store.run_dir(rid)) for rid in runs}
    missing = [rid for rid, f in files.items() if not f]
    if len(missing) == len(runs):
        what = f"run {target} has" if is_run else f"none of the {len(runs)} runs of {target} in the store has"
        raise InputError(f"{what} a recording (run before recordings existed, or with --set record=false)")
    for rid in missing:
        print(f"note: {rid}: no recording", file=sys.stderr)
    paths = [str(p) for f in files.values() for p in f]
    if no_spawn:
        return "\n".join(paths)
    command = viewer_command() + paths
    try:
        subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError as exc:
        raise InputError(f"cannot start the Rerun viewer {command[0]} ({exc.strerror or exc})") from None
    return f"opened {len(runs) - len(missing)} recording(s) in the Rerun viewer ({command[0]})"
