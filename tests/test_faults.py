"""Fault injection in real processes: SIGKILL mid-sweep and mid-run, damaged files, unsafe names."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import PLUGINS, cli, tree_digest, without_clock


def popen(*args: str) -> subprocess.Popen:
    """`rrlbench ARGS` in its own process group, so a kill takes its pool workers with it."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(PLUGINS), os.environ.get("PYTHONPATH")]))}
    return subprocess.Popen(
        [sys.executable, "-m", "harness.cli", *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True
    )


def kill_when(proc: subprocess.Popen, ready, group: bool = True, timeout: float = 300.0) -> bool:
    """SIGKILL the process group (or the process alone) once `ready()` holds; False if the command
    ended first."""
    deadline = time.monotonic() + timeout
    while not ready():
        if proc.poll() is not None or time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    if group:
        os.killpg(proc.pid, signal.SIGKILL)
    else:
        proc.kill()
    proc.wait()
    return True


def finished(res: Path) -> dict[str, dict[str, str]]:
    runs = res / "runs"
    return {d.name: tree_digest(d) for d in sorted(runs.iterdir()) if (d / "summary.json").exists()} if runs.exists() else {}


def metrics_rows(folder: Path) -> list[dict[str, str]]:
    if not (folder / "metrics.csv").exists():
        return []
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader((folder / "metrics.csv").open())]


SWEEP = """name = "kill-sweep"
seeds = 4
[[grid]]
algorithms = ["counter"]
env = "fetch-pick-place"
rewards = ["sparse"]
[[grid]]
algorithms = ["expert"]
env = "fetch-pick-place"
rewards = ["dense"]
[profiles.quick]
episodes = 6
[profiles.quick.algorithms]
counter = { config = { delay = 0.15 } }
"""


@pytest.mark.slow
def test_sweep_killed_at_several_points_loses_nothing(tmp_path):
    exp = tmp_path / "sweep.toml"
    exp.write_text(SWEEP)
    res = tmp_path / "results"
    args = ("reproduce", str(exp), "--workers", "2", "--results", str(res))
    kept: dict[str, dict[str, str]] = {}
    for target in (1, 3, 5):  # kill once this many runs have finished (others are mid-run)
        proc = popen(*args)
        assert kill_when(proc, lambda t=target: len(finished(res)) >= t), "the sweep ended before the kill"
        now = finished(res)
        for run, digest in kept.items():
            assert now[run] == digest  # finished before an earlier kill: byte for byte unchanged
        kept = now
    done = cli(*args, plugins=True)
    assert done.returncode == 0, done.stderr
    final = finished(res)
    assert len(final) == 8 and sorted((res / "runs").iterdir()) == sorted(res / "runs" / r for r in final)
    for run, digest in kept.items():
        assert final[run] == digest
    rows = list(csv.DictReader((res / "tables" / "kill-sweep" / "runs.csv").open()))
    assert len(rows) == 8 and {r["run_id"] for r in rows} == set(final) and {r["status"] for r in rows} == {"complete"}
    assert f"{8 - len(kept)} ran, {len(kept)} already complete, 0 failed" in done.stdout


BC = ["bc-separate", "--env", "fetch-pick-place", "--eval-every", "4", "--eval-episodes", "2", "--set", "lr=0.001",
      "--episodes", "40", "--set", "approach_episodes=20", "--set", "manipulate_episodes=10", "--set", "retract_episodes=10"]  # fmt: skip


@pytest.mark.slow
def test_bc_run_killed_midway_resumes_to_the_same_numbers(tmp_path):
    whole = cli("run", *BC, "--results", str(tmp_path / "whole"))
    assert whole.returncode == 0, whole.stderr
    (reference,) = (tmp_path / "whole" / "runs").iterdir()

    res = tmp_path / "killed"
    folder = res / "runs" / reference.name
    proc = popen("run", *BC, "--results", str(res))
    assert kill_when(proc, lambda: len(metrics_rows(folder)) >= 3 and (folder / "checkpoint.pt").exists())
    assert not (folder / "summary.json").exists()
    resumed = cli("run", *BC, "--results", str(res))
    assert resumed.returncode == 0, resumed.stderr
    assert "resumed from its checkpoint" in resumed.stderr
    assert metrics_rows(folder) == metrics_rows(reference)
    read = lambda f: json.loads((f / "summary.json").read_text())  # noqa: E731
    assert without_clock(read(folder)) == without_clock(read(reference))


A3C = ["a3c", "--env", "cartpole", "--reward", "dense", "--steps", "30000", "--eval-every", "3000", "--eval-episodes", "2",
       "--set", "workers=1"]  # fmt: skip


@pytest.mark.slow
def test_a3c_run_killed_midway_continues_from_its_checkpoint_and_says_where(tmp_path):
    """Not bit for bit (the workers start new episodes), but nothing before the checkpoint is lost or redone."""
    res = tmp_path / "results"
    proc = popen("run", *A3C, "--results", str(res))
    runs = res / "runs"
    ready = lambda: runs.exists() and any(len(metrics_rows(d)) >= 3 and (d / "checkpoint.pt").exists() for d in runs.iterdir())  # noqa: E731
    assert kill_when(proc, ready)
    (folder,) = runs.iterdir()
    assert not (folder / "summary.json").exists()
    before = metrics_rows(folder)
    resumed = cli("run", *A3C, "--results", str(res))
    assert resumed.returncode == 0, resumed.stderr
    assert "resumed from its checkpoint" in resumed.stderr and "not bit for bit" in resumed.stderr
    rows = metrics_rows(folder)
    kept = next(i for i, r in enumerate(rows) if r.get("resumed_from_step"))
    assert 2 <= kept <= len(before) and [{k: v for k, v in r.items() if k != "resumed_from_step"} for r in rows[:kept]] == [
        {k: v for k, v in r.items() if k != "resumed_from_step"} for r in before[:kept]
    ]
    resumed_at = int(rows[kept]["resumed_from_step"])
    assert resumed_at == int(rows[kept - 1]["env_step"]) and int(rows[kept]["env_step"]) > resumed_at
    assert [r["resumed_from_step"] for r in rows if r["resumed_from_step"]] == [str(resumed_at)]  # its first row only
    steps = [int(r["env_step"]) for r in rows]
    assert steps == sorted(steps) and steps[-1] >= 30000 and len(set(steps)) == len(steps)
    episodes = [int(r["episode"]) for r in rows]
    assert episodes == sorted(episodes)  # the episode count carries on
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["resumed_at"] == str(resumed_at) and summary["env_steps"] == steps[-1]


@pytest.fixture(scope="module")
def finished_bc_run(tmp_path_factory) -> Path:
    res = tmp_path_factory.mktemp("bc") / "results"
    out = cli("run", *BC[:10], "8", "--set", "approach_episodes=4", "--set", "manipulate_episodes=2", "--set", "retract_episodes=2",
              "--results", str(res))  # fmt: skip
    assert out.returncode == 0, out.stderr
    return res


@pytest.fixture
def bc_run(finished_bc_run, tmp_path):
    """A store of its own for each test, holding a copy of one finished BC run (made once)."""
    res = shutil.copytree(finished_bc_run, tmp_path / "results")
    (folder,) = (res / "runs").iterdir()
    return res, folder, json.loads((folder / "summary.json").read_text())


def rerun(res: Path, folder: Path):
    spec = json.loads((folder / "spec.json").read_text())["spec"]
    sets = [
        a
        for k, v in spec["config"].items()
        if k in ("approach_episodes", "manipulate_episodes", "retract_episodes")
        for a in ("--set", f"{k}={v}")
    ]
    evals = ["--eval-every", str(spec["eval_every"]), "--eval-episodes", str(spec["eval_episodes"]), "--set", f"lr={spec['config']['lr']}"]
    return cli("run", spec["algorithm"], "--env", spec["env"], "--episodes", str(spec["episodes"]), *evals, *sets, "--results", str(res))


@pytest.mark.parametrize(
    "damage, note",
    [
        (lambda f: (f / "metrics.csv").write_text((f / "metrics.csv").read_text()[:-30]), "metrics.csv"),
        (lambda f: (f / "metrics.csv").write_text("\n".join((f / "metrics.csv").read_text().splitlines()[:-1]) + "\n"), "metrics.csv"),
        (lambda f: (f / "summary.json").write_text((f / "summary.json").read_text()[:40]), "summary.json is truncated"),
    ],
    ids=["metrics-cut-mid-line", "metrics-last-row-lost", "summary-truncated"],
)
def test_damaged_finished_run_is_reported_and_redone(bc_run, damage, note):
    res, folder, summary = bc_run
    damage(folder)
    out = rerun(res, folder)
    assert out.returncode == 0, out.stderr
    assert note in out.stderr and "redoing the run" in out.stderr and out.stderr.count("note:") == 1
    assert without_clock(json.loads((folder / "summary.json").read_text())) == without_clock(summary)


def test_unfinished_run_resumes_and_a_corrupt_checkpoint_means_starting_over(bc_run):
    res, folder, summary = bc_run
    (folder / "summary.json").unlink()  # as if killed after the last checkpoint
    out = rerun(res, folder)
    assert "resumed from its checkpoint" in out.stderr
    assert without_clock(json.loads((folder / "summary.json").read_text())) == without_clock(summary)

    (folder / "summary.json").unlink()
    (folder / "checkpoint.pt").write_bytes((folder / "checkpoint.pt").read_bytes()[:100])
    out = rerun(res, folder)
    assert out.returncode == 0 and "could not be used" in out.stderr and "starting again from zero" in out.stderr
    assert without_clock(json.loads((folder / "summary.json").read_text())) == without_clock(summary)


def test_unsafe_plugin_names_never_become_folders(tmp_path):
    listing = json.loads(cli("list", "--json", plugins=True).stdout)
    assert "../escape" in listing["broken_plugins"]
    out = cli("run", "../escape", "--env", "fetch-pick-place", "--results", str(tmp_path / "r"), plugins=True)
    assert out.returncode == 2 and "failed to load" in out.stderr
    assert not (tmp_path / "r" / "runs").exists() or not any((tmp_path / "r" / "runs").iterdir())
    assert not (tmp_path / "escape").exists()


@pytest.mark.slow
def test_pool_workers_end_with_a_killed_sweep(tmp_path):
    exp = tmp_path / "slow.toml"
    exp.write_text(SWEEP.replace("delay = 0.15", "delay = 0.5").replace("episodes = 6", "episodes = 10"))
    res = tmp_path / "results"
    proc = popen("reproduce", str(exp), "--workers", "2", "--results", str(res))
    # Both workers are inside a 5 s run once their spec.json files exist; then only the sweep's own
    # process is killed, not its group.
    assert kill_when(proc, lambda: len(list((res / "runs").glob("*/spec.json"))) >= 2 if (res / "runs").exists() else False, group=False)
    time.sleep(8)  # long enough for a surviving worker to finish its run
    assert finished(res) == {}


COUNTER_RUN = ["counter", "--env", "fetch-pick-place", "--episodes", "40", "--eval-every", "2", "--set", "delay=0.1"]


@pytest.mark.slow
def test_a_run_folder_deleted_while_its_run_goes_is_never_a_half_run_counted_complete(tmp_path):
    """Issue 40, defect 2: the worker used to write summary.json, metrics.csv (and checkpoint.pt)
    into a fresh folder without spec.json; every rerun then said "already complete"."""
    res = tmp_path / "results"
    proc = popen("run", *COUNTER_RUN, "--results", str(res))
    runs = res / "runs"
    deadline = time.monotonic() + 120
    while not (runs.exists() and any(len(metrics_rows(d)) >= 2 for d in runs.iterdir())):
        assert proc.poll() is None and time.monotonic() < deadline, "the run ended before its folder could be deleted"
        time.sleep(0.05)
    (folder,) = runs.iterdir()
    import shutil

    for _ in range(50):  # the run may write a file into it while rmtree empties it: again, as a user would
        try:
            shutil.rmtree(folder)
            break
        except OSError:
            time.sleep(0.01)
    else:
        pytest.fail(f"{folder} could not be deleted while its run went")
    assert proc.wait(timeout=120) == 1  # the run failed: its folder is gone
    assert not folder.exists() or not (folder / "summary.json").exists()
    again = cli("run", *COUNTER_RUN, "--results", str(res), plugins=True)
    assert again.returncode == 0, again.stderr
    assert "already complete" not in again.stdout + again.stderr
    assert json.loads((folder / "spec.json").read_text())["run_id"] == folder.name
    assert len(metrics_rows(folder)) == 20 and (folder / "summary.json").exists()
