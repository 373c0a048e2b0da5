"""A sweep asked to stop, a dead worker, two sweeps on one store: real processes, real signals.

Each fault is followed by a rerun, whose store must hold the same figures as a sweep never disturbed.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest
from test_faults import finished, popen

from conftest import cli, pool_workers, running, without_clock

# 8 runs of about 4 s each (the test plugin `counter` sleeps; no simulator), two at a time.
SWEEP = """name = "stop-sweep"
seeds = 8
[[grid]]
algorithms = ["counter"]
env = "fetch-pick-place"
rewards = ["sparse"]
[profiles.quick]
episodes = 8
eval_every = 2
[profiles.quick.algorithms]
counter = { config = { delay = 0.5 } }
"""


def started(res: Path) -> set[str]:
    runs = res / "runs"
    return {p.parent.name for p in runs.glob("*/spec.json")} if runs.exists() else set()


def wait_for(check, proc, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        assert proc.poll() is None, "the sweep ended first"
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def summaries(res: Path) -> dict[str, dict]:
    return {name: without_clock(json.loads((res / "runs" / name / "summary.json").read_text())) for name in finished(res)}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, dict[str, dict]]:
    """The sweep run undisturbed: what every store must hold after a fault and a rerun."""
    root = tmp_path_factory.mktemp("ref")
    exp = root / "sweep.toml"
    exp.write_text(SWEEP)
    done = cli("reproduce", str(exp), "--workers", "2", "--results", str(root / "results"), "--no-report", plugins=True)
    assert done.returncode == 0, done.stderr
    return exp, summaries(root / "results")


@pytest.mark.slow
@pytest.mark.parametrize(
    "how, code",
    [("sigint-group", 130), ("sigint-main", 130), ("sigterm-main", 143)],
)
def test_a_stopped_sweep_ends_in_seconds_starts_nothing_new_and_a_rerun_completes_it(reference, tmp_path, how, code):
    exp, expected = reference
    res = tmp_path / "results"
    proc = popen("reproduce", str(exp), "--workers", "2", "--results", str(res), "--no-report")
    wait_for(lambda: len(started(res)) >= 3, proc)  # the first runs finished, the next two taken
    # Both workers took their second run within moments of each other; the next are ~3 s away. Signal
    # in between, so that every run started before the snapshot and none is due to start.
    time.sleep(1.0)
    before = started(res)
    workers = pool_workers(proc.pid)
    assert len(workers) == 2
    t0 = time.monotonic()
    if how == "sigint-group":
        os.killpg(proc.pid, signal.SIGINT)
    else:
        os.kill(proc.pid, signal.SIGINT if how == "sigint-main" else signal.SIGTERM)
    proc.wait(timeout=30)
    took = time.monotonic() - t0
    assert proc.returncode == code
    assert took < 10, f"the sweep took {took:.1f} s to stop"
    time.sleep(1.0)
    assert started(res) <= before | set(), "a run started after the signal"
    assert not [w for w in workers if running(w)], "a worker outlived the sweep"
    again = cli("reproduce", str(exp), "--workers", "2", "--results", str(res), "--no-report", plugins=True)
    assert again.returncode == 0, again.stderr
    assert summaries(res) == expected


@pytest.mark.slow
def test_a_killed_worker_fails_its_own_run_only_and_the_sweep_goes_on(reference, tmp_path):
    exp, expected = reference
    res = tmp_path / "results"
    proc = popen("reproduce", str(exp), "--workers", "2", "--results", str(res), "--no-report")
    wait_for(lambda: len(started(res)) >= 2, proc)
    victim = pool_workers(proc.pid)[0]
    os.kill(victim, signal.SIGKILL)
    assert proc.wait(timeout=120) == 1  # one run failed, the sweep ran the rest
    failures = [json.loads(p.read_text()) for p in (res / "runs").glob("*/failed.json")]
    assert len(failures) == 1 and "killed by SIGKILL" in failures[0]["error"]
    assert len(finished(res)) == len(expected) - 1
    again = cli("reproduce", str(exp), "--workers", "2", "--results", str(res), "--no-report", plugins=True)
    assert again.returncode == 0, again.stderr
    assert summaries(res) == expected


@pytest.mark.slow
def test_a_second_sweep_on_the_same_store_is_refused_and_the_first_completes(reference, tmp_path):
    exp, expected = reference
    res = tmp_path / "results"
    proc = popen("reproduce", str(exp), "--workers", "2", "--results", str(res), "--no-report")
    wait_for(lambda: len(started(res)) >= 1, proc)
    second = cli("reproduce", str(exp), "--workers", "2", "--results", str(res), "--no-report", plugins=True)
    assert second.returncode == 2 and "in use by another rrlbench process" in second.stderr
    assert len(second.stderr.strip().splitlines()) == 1
    assert proc.wait(timeout=120) == 0
    assert summaries(res) == expected and len(list((res / "runs").iterdir())) == len(expected)


def test_a_lock_left_by_a_killed_process_does_not_block(tmp_path):
    res = tmp_path / "results"
    res.mkdir()
    (res / ".rrlbench.lock").write_text("pid 999999999, rrlbench reproduce, since long ago\n")
    out = cli("run", "counter", "--env", "fetch-pick-place", "--episodes", "2", "--results", str(res), plugins=True)
    assert out.returncode == 0, out.stderr
