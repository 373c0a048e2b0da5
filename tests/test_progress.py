"""The sweep's progress display: progress.json as a run writes it, the redrawn and the plain lines."""

import io
import json
import re
import time

import pytest

from conftest import cli
from harness.progress import ProgressFile, SweepDisplay, duration, read_progress
from harness.spec import RunSpec

A3C = RunSpec("a3c", "cartpole", "dense", 0, steps=100_000)
BC = RunSpec("bc-e2e", "fetch-pick-place", "sparse", 1, episodes=2000)


def started(root, rid, unit, total, done, figure=None, ago=10.0):
    """A run folder whose progress file says `done` units, begun `ago` seconds back."""
    folder = root / "runs" / rid
    folder.mkdir(parents=True)
    progress = ProgressFile(folder / "progress.json", unit, total, "return_mean", every=0.0)
    progress.started -= ago
    progress.update(done, figure)
    return folder


def test_progress_file_throttles_and_keeps_the_last_figure(tmp_path):
    path = tmp_path / "progress.json"
    p = ProgressFile(path, "steps", 1000, "return_mean", every=60.0)
    assert json.loads(path.read_text())["done"] == 0  # written at once when the run begins
    p.update(10)
    assert json.loads(path.read_text())["done"] == 0  # within `every`: not rewritten
    p.row({"episode": 3, "env_step": 200, "return_mean": 21.5})  # an evaluation point is written at once
    doc = read_progress(tmp_path)
    assert doc is not None and (doc.done, doc.total, doc.figure) == (200, 1000, ("return_mean", 21.5))
    (tmp_path / "progress.json").write_text("{not json")
    assert read_progress(tmp_path) is None


def test_duration_reads_like_a_clock():
    assert [duration(s) for s in (None, 12, 245, 3720)] == ["?", "12s", "4m05s", "1h02m"]


def test_live_lines_show_each_running_run_and_the_sweep(tmp_path):
    started(tmp_path, "a", "steps", 100_000, 45_000, figure=212.3, ago=100.0)
    out = io.StringIO()
    display = SweepDisplay([("a", A3C), ("b", BC)], tmp_path, workers=2, stream=out, live=True)
    display.begun -= 200  # the files were written after the sweep began
    display.refresh()
    text = out.getvalue()
    line = next(x for x in text.split("\n") if "a3c" in x)
    assert "a3c cartpole/dense seed 0  45000/100000 steps (45%)  return_mean=212.3" in line
    assert re.search(r"4\d\d steps/s  ETA 2m0\ds", line), line  # 45000 steps in 100 s: 55000 left take ~122 s
    assert "sweep: 0/2 done, 1 running, 0 failed, 1 queued" in text
    display.refresh()  # redrawn in place: the cursor goes back over the lines it drew
    assert "\x1b[2F\x1b[J" in out.getvalue()


def test_plain_lines_start_and_finish_once_each(tmp_path):
    out = io.StringIO()
    display = SweepDisplay([("a", A3C), ("b", BC)], tmp_path, workers=1, stream=out, live=False)
    started(tmp_path, "a", "steps", 100_000, 1000, ago=0.0)
    started(tmp_path, "b", "episodes", 2000, 0, ago=0.0)
    display.begun -= 5
    display.refresh()
    display.refresh()  # nothing new: no second start line
    display.finished("a", "done", {"return_mean": 480.0})
    display.finished("b", "failed", error="RuntimeError: boom")
    lines = out.getvalue().splitlines()
    assert [x.split()[0] for x in lines] == ["start", "start", "finish", "finish"]
    assert "\x1b" not in out.getvalue()
    assert lines[2].startswith("finish a3c cartpole/dense seed 0: done, return_mean=480 in ")
    assert "sweep: 1/2 done, 1 running, 0 failed, 0 queued" in lines[2]
    assert lines[3].startswith("finish bc-e2e fetch-pick-place/sparse seed 1: failed: RuntimeError: boom")
    assert "sweep: 1/2 done, 0 running, 1 failed, 0 queued, ETA 0s" in lines[3]


def test_an_earlier_attempts_file_is_not_shown_as_running(tmp_path):
    started(tmp_path, "a", "steps", 100_000, 5000, ago=3600.0)
    out = io.StringIO()
    display = SweepDisplay([("a", A3C)], tmp_path, workers=1, stream=out, live=False)
    display.refresh()
    assert out.getvalue() == ""


def test_sweep_eta_from_finished_runs(tmp_path):
    display = SweepDisplay([(str(i), A3C) for i in range(5)], tmp_path, workers=2, stream=io.StringIO(), live=False)
    display.durations = [100.0, 100.0]
    display.ended = {"0": "done", "1": "done"}
    started(tmp_path, "2", "steps", 100_000, 50_000, ago=50.0)  # 50 s left
    display.begun -= 100
    display.refresh()
    eta = display.eta_s()
    assert eta is not None and abs(eta - (50 + 2 * 100) / 2) < 2  # the two queued ones take 100 s each, on 2 workers


SWEEP = """name = "progress-lines"
seeds = 2
[[grid]]
algorithms = ["random", "a3c"]
env = "cartpole"
rewards = ["dense"]
[profiles.quick]
steps = 1000
eval_every = 500
[profiles.quick.algorithms]
random = { episodes = 20, eval_every = 10 }
a3c = { eval_episodes = 1, config = { workers = 1 } }
"""


@pytest.mark.slow  # real sweeps through the CLI, about a minute: the slow session (CI) runs it
def test_a_sweep_writes_plain_start_and_finish_lines_when_stderr_is_not_a_terminal(tmp_path):
    exp = tmp_path / "exp.toml"
    exp.write_text(SWEEP)
    t0 = time.time()
    done = cli("reproduce", str(exp), "--workers", "2", "--results", str(tmp_path / "store"), "--no-report")
    assert done.returncode == 0, done.stderr
    assert time.time() - t0 < 300
    lines = done.stderr.splitlines()
    assert "\x1b" not in done.stderr and "\r" not in done.stderr  # a log stays readable: no redraws
    for algorithm in ("random", "a3c"):
        for seed in (0, 1):
            who = f"{algorithm} cartpole/dense seed {seed}"
            assert sum(x.startswith(f"start  {who} (") for x in lines) == 1, done.stderr
            assert sum(x.startswith(f"finish {who}: done, return_mean=") for x in lines) == 1, done.stderr
    assert [x for x in lines if x.startswith("finish")][-1].endswith("sweep: 4/4 done, 0 running, 0 failed, 0 queued, ETA 0s")
    assert not list((tmp_path / "store" / "runs").glob("*/progress.json"))  # removed when each run completed
