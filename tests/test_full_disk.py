"""A full disk ends a run instead of hanging it (issue 40, defect 3), on a small tmpfs.

Rerun's file writer thread dies on ENOSPC and its `RecordingStream.flush` then waited for ever (a
sweep stayed blocked in `Recording.row` for over 10 minutes). The tests mount a tmpfs of a few MB
(they run as root) and are skipped, with the reason, where mounting is not allowed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from conftest import PLUGINS
from harness.store import Store

pytestmark = pytest.mark.slow
SENTENCE = "no space left on device while writing the recording"


@pytest.fixture
def small_disk(tmp_path):
    mount = tmp_path / "disk"
    mount.mkdir()
    try:
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"cannot mount a tmpfs here ({exc})")
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root: {done.stderr.strip()})")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True, timeout=30)


RECORD_UNTIL_FULL = """
import sys, time
from pathlib import Path
import numpy as np
from harness.telemetry import Recording, RecordOptions
try:
    from harness.telemetry import RecordingError
except ImportError:  # before issue 40: let the test show the hang itself
    RecordingError = OSError
folder = Path(sys.argv[1])
rec = Recording(folder, "imager_fetch-pick-place_sparse_s0_000000000000", "fetch-pick-place", RecordOptions())
rng = np.random.default_rng(0)
start = time.monotonic()
try:
    for point in range(1000):
        with rec.rollout(0, point, point, point * 50) as r:
            for _ in range(10):
                r.image("frame", rng.integers(0, 256, (84, 336), dtype=np.uint8))
                r.next()
        rec.row({"episode": point, "env_step": point * 50, "success_rate": 0.5})
    rec.close()
    print("no error")
except RecordingError as exc:
    print(f"error after {time.monotonic() - start:.1f} s: {exc}")
    try:
        rec.close()
    except RecordingError as again:
        print(f"close: {again}")
"""


def test_a_recording_that_fills_the_disk_raises_one_sentence_instead_of_hanging(small_disk):
    try:
        done = subprocess.run([sys.executable, "-c", RECORD_UNTIL_FULL, str(small_disk)], capture_output=True, text=True, timeout=90)
    except subprocess.TimeoutExpired:
        pytest.fail("the recording hung on the full disk (Rerun's flush waited for ever)")
    lines = done.stdout.strip().splitlines()
    assert done.returncode == 0 and len(lines) == 2, done.stdout + done.stderr
    assert lines[0].endswith(f": {SENTENCE}") and lines[1] == f"close: {SENTENCE}"
    assert float(lines[0].split()[2]) < 30


SWEEP = """name = "full-disk"
seeds = 4
[[grid]]
algorithms = ["imager"]
env = "fetch-pick-place"
rewards = ["sparse"]
[profiles.quick]
episodes = 10
[profiles.quick.algorithms]
imager = { config = { frames = 2 } }
"""


def test_a_sweep_on_a_disk_that_fills_ends_with_its_runs_failed_in_one_sentence(small_disk, tmp_path):
    exp = tmp_path / "full.toml"
    exp.write_text(SWEEP)
    path = os.pathsep.join(filter(None, [str(PLUGINS), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "PYTHONFAULTHANDLER": "1", "PYTHONPATH": path}
    command = [sys.executable, "-m", "harness.cli", "reproduce", str(exp), "--results", str(small_disk), "--no-report"]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGABRT)  # faulthandler: where every process of it waits
        out, err = proc.communicate()
        pytest.fail(f"the sweep hung on the full disk (Rerun's flush waited for ever):\n{out}\n{err[-6000:]}")
    assert proc.returncode == 1, out + err
    assert SENTENCE in out + err and "Traceback" not in err, out + err
    runs = sorted(p.name for p in (small_disk / "runs").iterdir())
    complete = [r for r in runs if Store(small_disk).is_complete(r)]
    assert len(complete) < 4  # the disk cannot hold them all, and no half-written run counts
    for name in complete:
        assert (small_disk / "runs" / name / "recording.rrd").exists()
