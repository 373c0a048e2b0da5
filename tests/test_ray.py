"""The Ray executor against the local pool, on a local Ray instance confined to loopback."""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import CLOCK, PLUGINS, cli, private_net_available

pytest.importorskip("ray")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not private_net_available(), reason="needs `unshare -n` (root) to keep Ray on loopback"),
]

SWEEP = """name = "ray-vs-local"
seeds = 2
[[grid]]
algorithms = ["expert", "random", "bc-separate-freeze"]
env = "fetch-pick-place"
rewards = ["sparse"]
[[grid]]
algorithms = ["counter"]
env = "fetch-pick-place"
rewards = ["sparse"]
[profiles.quick]
episodes = 8
eval_every = 2
[profiles.quick.algorithms]
bc-separate-freeze = { eval_episodes = 2, config = { approach_episodes = 4, manipulate_episodes = 2, retract_episodes = 2 } }
"""
QUICK = "[profiles.quick]\nepisodes = 2\n"


def table(path):
    return [{k: v for k, v in row.items() if k not in CLOCK} for row in csv.DictReader(path.open())]


def test_ray_and_local_sweeps_give_the_same_tables(tmp_path):
    exp = tmp_path / "exp.toml"
    exp.write_text(SWEEP)
    local = cli("reproduce", str(exp), "--workers", "2", "--results", str(tmp_path / "local"), plugins=True)
    assert local.returncode == 0, local.stderr
    ray = cli(
        "reproduce", str(exp), "--executor", "ray", "--workers", "2", "--results", str(tmp_path / "ray"), plugins=True, private_net=True
    )
    assert ray.returncode == 0, ray.stderr
    assert "8 ran, 0 already complete, 0 failed" in ray.stdout
    a, b = (table(tmp_path / d / "tables" / "ray-vs-local" / "runs.csv") for d in ("local", "ray"))
    assert a == b and len(a) == 8
    for row in a:
        ma, mb = (table(tmp_path / d / "runs" / row["run_id"] / "metrics.csv") for d in ("local", "ray"))
        assert ma == mb

    again = cli("reproduce", str(exp), "--executor", "ray", "--results", str(tmp_path / "ray"), plugins=True, private_net=True)
    assert again.returncode == 0 and "0 ran, 8 already complete" in again.stdout


def test_a_failing_run_under_ray_is_marked_and_the_sweep_goes_on(tmp_path):
    exp = tmp_path / "flaky.toml"
    exp.write_text('name = "f"\nseeds = 2\n[[grid]]\nalgorithms = ["flaky"]\nenv = "fetch-pick-place"\nrewards = ["sparse"]\n' + QUICK)
    out = cli(
        "reproduce", str(exp), "--executor", "ray", "--workers", "2", "--results", str(tmp_path / "r"), plugins=True, private_net=True
    )
    assert out.returncode == 1
    rows = list(csv.DictReader((tmp_path / "r" / "tables" / "f" / "runs.csv").open()))
    assert [(r["seed"], r["status"]) for r in rows] == [("0", "complete"), ("1", "failed")]


def test_ray_input_errors(tmp_path):
    out = cli("reproduce", "references", "--address", "127.0.0.1:6379", "--results", str(tmp_path))
    assert out.returncode == 2 and "--address names a Ray cluster" in out.stderr


STOP = """name = "ray-stop"
seeds = 6
[[grid]]
algorithms = ["counter"]
env = "fetch-pick-place"
rewards = ["sparse"]
[profiles.quick]
episodes = 40
eval_every = 2
[profiles.quick.algorithms]
counter = { config = { delay = 0.25 } }
"""


def _in_netns(netns: str) -> list[int]:
    """The processes in this network namespace (the sweep's private one, and so its Ray instance's)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if os.readlink(entry / "ns" / "net") == netns:
                    found.append(int(entry.name))
            except OSError:
                continue
    return found


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["sigterm", "sigint"])
def test_a_stopped_ray_sweep_exits_as_the_local_pool_does_and_leaves_no_ray_process(tmp_path, signum, code):
    """Issue 40, defect 4: `ray.init` replaced the harness's SIGTERM handler, so a Ray sweep exited 15
    with Ray's stack dump instead of 143 and the harness's one line."""
    exp = tmp_path / "stop.toml"
    exp.write_text(STOP)
    res = tmp_path / "results"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(PLUGINS), os.environ.get("PYTHONPATH")]))}
    args = ["reproduce", str(exp), "--executor", "ray", "--workers", "2", "--results", str(res), "--no-report"]
    command = ["unshare", "-n", "sh", "-c", 'ip link set lo up && exec "$@"', "sh", sys.executable, "-m", "harness.cli", *args]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while len(list(res.glob("runs/*/spec.json"))) < 2:  # two runs going as Ray tasks
            assert proc.poll() is None and time.monotonic() < deadline, "the sweep ended or took too long to start"
            time.sleep(0.1)
        netns = os.readlink(f"/proc/{proc.pid}/ns/net")
        os.kill(proc.pid, signum)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == code, err
    stopped = [line for line in err.splitlines() if line.startswith("rrlbench: stopped by")]
    assert len(stopped) == 1 and stopped[0].startswith(f"rrlbench: stopped by {signal.Signals(signum).name}: "), err
    assert "Traceback" not in err, err
    deadline = time.monotonic() + 15
    while (left := _in_netns(netns)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not left, f"Ray processes outlived the sweep: {left}"
    again = cli(*args, plugins=True, private_net=True)
    assert again.returncode == 0, again.stderr
    assert ", 0 failed" in again.stdout, again.stdout
