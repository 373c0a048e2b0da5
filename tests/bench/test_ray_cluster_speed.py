"""Ray's sweep path on a cluster that is already running, against the local pool, on runs long enough to matter.

The Ray rows of test_sweep_speed.py start a fresh local instance per sweep, whose start and stop (a
few seconds) weigh heavily beside runs of about 6 s. Here one loopback cluster (a head of 2 CPUs, in
namespaces of its own, as in tests/test_ray_cluster.py) is started once for the module, and each
round is a sweep through `--address` against it; the runs are 1000 expert episodes, about a minute
each on an idle core, so the ratio measures what the harness's Ray path costs a real sweep: shipping
the code, a task per run, the results coming back. The issue's goal: 0.95 of the local pool.
"""

from __future__ import annotations

import itertools
import os
import secrets
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from conftest import children, cli, private_net_available

from .conftest import record

pytestmark = pytest.mark.bench
RUNS = 4
EPISODES = 1000  # a run of the expert: about a minute on an idle core
PORT = 6379  # the namespace's loopback is its own
SWEEP = f"""name = "bench-long-sweep"
seeds = {RUNS}
[[grid]]
algorithms = ["expert"]
env = "fetch-pick-place"
rewards = ["sparse"]
[profiles.quick]
episodes = {EPISODES}
eval_every = {EPISODES}
"""


def start_cluster(cpus: int = 2) -> tuple[subprocess.Popen, int, dict[str, str], Path]:
    """A Ray head of `cpus` CPUs on loopback, in a network and process namespace of its own, left running:
    (the unshare process, the namespace's first process as seen from here, the env to reach it, its temp folder)."""
    ray = shlex.quote(str(Path(sys.executable).parent / "ray"))
    nodes = Path(tempfile.mkdtemp(prefix="rrl-bench-ray-", dir="/tmp"))  # short: Ray's sockets live there
    env = {**os.environ, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    head = f"--node-ip-address 127.0.0.1 --num-cpus {cpus} --include-dashboard=false --disable-usage-stats"
    script = (
        f"ip link set lo up && {ray} start --head --port {PORT} {head} --temp-dir {shlex.quote(str(nodes / 'head'))} >/dev/null"
        " && echo up && exec sleep 86400"
    )
    proc = subprocess.Popen(["unshare", "-n", "-p", "-f", "--mount-proc", "sh", "-c", script], stdout=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "up", "the loopback Ray head did not start"
    (inner,) = children(proc.pid)
    return proc, inner, env, nodes


def stop_cluster(proc: subprocess.Popen, inner: int, nodes: Path) -> None:
    os.kill(inner, signal.SIGKILL)  # the namespace's first process: the kernel ends every process in it
    proc.wait(timeout=60)
    shutil.rmtree(nodes, ignore_errors=True)


def ray_sweep(inner: int, env: dict[str, str], exp: Path, store: str) -> None:
    """`rrlbench reproduce` through --address, in the cluster's network namespace (nsenter)."""
    args = ["reproduce", str(exp), "--executor", "ray", "--address", f"127.0.0.1:{PORT}", "--results", store, "--no-report"]
    command = ["nsenter", "-t", str(inner), "-n", "--", sys.executable, "-m", "harness.cli", *args]
    out = subprocess.run(command, capture_output=True, text=True, env=env, timeout=1800)
    assert out.returncode == 0, out.stderr


@pytest.fixture(scope="module")
def running_cluster() -> Iterator[tuple[int, dict[str, str]]]:
    pytest.importorskip("ray")
    if not private_net_available() or shutil.which("nsenter") is None:
        pytest.skip("needs `unshare -n -p` and nsenter (root) to keep Ray on loopback")
    proc, inner, env, nodes = start_cluster()
    try:
        yield inner, env
    finally:
        stop_cluster(proc, inner, nodes)


@pytest.mark.parametrize("executor", ["local", "ray-cluster"])
def test_long_sweep_throughput(benchmark, tmp_path, request, executor):
    exp = tmp_path / "sweep.toml"
    exp.write_text(SWEEP)
    fresh = (str(tmp_path / f"store{i}") for i in itertools.count())
    if executor == "local":

        def sweep() -> None:
            out = cli("reproduce", str(exp), "--workers", "2", "--results", next(fresh), "--no-report")
            assert out.returncode == 0, out.stderr

    else:
        inner, env = request.getfixturevalue("running_cluster")

        def sweep() -> None:
            ray_sweep(inner, env, exp, next(fresh))

    benchmark.pedantic(sweep, rounds=2, warmup_rounds=0)
    record(benchmark, "sweep_long_local_2" if executor == "local" else "sweep_ray_cluster_2", RUNS)
