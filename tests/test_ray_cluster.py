"""The Ray executor on a real two-node cluster: a head and a worker node on this machine, on loopback.

Everything runs in one script in namespaces of its own (`unshare -n -p -f --mount-proc`): a network
with only loopback up, so the nodes talk over 127.0.0.1 and every port is free; and its own process
ids, so `ray stop` stops this cluster's processes only (and the kernel ends any left when it exits).
The cluster uses Ray's token authentication with a throwaway token, as a real one would.
"""

from __future__ import annotations

import csv
import json
import os
import secrets
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from conftest import cli, private_net_available
from harness.provenance import provenance

pytest.importorskip("ray")


def _namespaces_available() -> bool:
    try:
        return subprocess.run(["unshare", "-n", "-p", "-f", "--mount-proc", "true"], capture_output=True, timeout=30).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not private_net_available() or not _namespaces_available(), reason="needs `unshare -n -p` (root) to keep Ray on loopback"
    ),
]

REPO = Path(__file__).resolve().parent.parent
RAY = Path(sys.executable).parent / "ray"
PORT = 6379  # the namespace's loopback is its own: any port is free there

# Test-only plugins, declared like the ones in tests/plugins. `where` writes where it ran (Ray node,
# process, the harness package it imported) into its run folder; `dies-once` ends its worker process
# at its first attempt (a marker file in its run folder says which attempt it is); `dies-always` at
# every attempt (and counts them).
PLUGIN = """
import json, os, sys, time
from dataclasses import dataclass
from harness.plugin import Algorithm

@dataclass(frozen=True)
class Config:
    delay: float = 2.0

def count(ctx):
    for ep in range(1, ctx.spec.episodes + 1):
        ctx.log(episode=ep, env_step=ep * 50, success_rate=(ctx.spec.seed + ep) / 100)
    return {"episodes": ctx.spec.episodes, "env_steps": ctx.spec.episodes * 50, "success_rate": (ctx.spec.seed + ctx.spec.episodes) / 100}

def where(ctx):
    time.sleep(ctx.config.delay)  # long enough that both nodes are busy at once
    ray = sys.modules.get("ray")
    node = ray.get_runtime_context().get_node_id() if ray is not None and ray.is_initialized() else None
    doc = {"node": node, "pid": os.getpid(), "harness": sys.modules["harness"].__file__}
    (ctx.run_dir / "where.json").write_text(json.dumps(doc))
    return count(ctx)

def dies_once(ctx):
    marker = ctx.run_dir / "died"
    if not marker.exists():
        marker.write_text(str(os.getpid()))
        os._exit(1)
    return count(ctx)

def dies_always(ctx):
    with (ctx.run_dir / "attempts").open("a") as f:
        f.write(f"{os.getpid()} ")
    os._exit(1)

WHERE = Algorithm(name="where", envs={"fetch-pick-place": ("sparse",)}, config=Config, train=where, default_budget=3)
DIES_ONCE = Algorithm(name="dies-once", envs={"fetch-pick-place": ("sparse",)}, config=Config, train=dies_once, default_budget=3)
DIES_ALWAYS = Algorithm(name="dies-always", envs={"fetch-pick-place": ("sparse",)}, config=Config, train=dies_always, default_budget=3)
"""
ENTRY_POINTS = "[rrlbench.algorithms]\n" + "".join(
    f"{n} = rrl_clusterplugins:{n.upper().replace('-', '_')}\n" for n in ("where", "dies-once", "dies-always")
)

SWEEP = """name = "two-nodes"
seeds = 2
[[grid]]
algorithms = ["where"]
env = "fetch-pick-place"
rewards = ["sparse"]
[[grid]]
algorithms = ["expert", "random"]
env = "fetch-pick-place"
rewards = ["sparse"]
[profiles.quick]
episodes = 8
eval_every = 2
"""
RETRY = """name = "retry"
seeds = 1
[[grid]]
algorithms = ["dies-once", "dies-always"]
env = "fetch-pick-place"
rewards = ["sparse"]
[profiles.quick]
episodes = 3
"""
CLOCK = {"wall_s", "metrics_sha256", "summary_sha256"}


def table(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k not in CLOCK} for row in csv.DictReader(path.open())]


def cluster_script(nodes: Path, sweeps: dict[str, list[str]], out: Path) -> str:
    """Start a head and a worker node (one CPU each, 127.0.0.1 only, each with a temp folder of its
    own under `nodes`, as on two machines), run `rrlbench ARGS` for each sweep (its stdout, stderr and
    exit status to out/NAME.out, .err, .rc), and stop Ray whatever happened."""
    ray, q = shlex.quote(str(RAY)), shlex.quote
    lines = [
        "ip link set lo up || exit 1",
        f"trap '{ray} stop --force >/dev/null 2>&1' EXIT",
    ]
    node = "--node-ip-address 127.0.0.1 --num-cpus 1 --disable-usage-stats"
    lines.append(f"{ray} start --head --port {PORT} {node} --include-dashboard=false --temp-dir {q(str(nodes / 'head'))} || exit 1")
    lines.append(f"{ray} start --address 127.0.0.1:{PORT} {node} --temp-dir {q(str(nodes / 'worker'))} || exit 1")
    for name, args in sweeps.items():
        command = shlex.join([sys.executable, "-m", "harness.cli", *args])
        to = out / name
        lines.append(f"{command} >{q(f'{to}.out')} 2>{q(f'{to}.err')}; echo $? >{q(f'{to}.rc')}")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A local sweep, then both sweeps on a two-node cluster; the folder holding all of it."""
    tmp = tmp_path_factory.mktemp("cluster")
    plugins = tmp / "plugins"
    dist = plugins / "rrlbench_clusterplugins-0.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: rrlbench-clusterplugins\nVersion: 0.0\n")
    (dist / "entry_points.txt").write_text(ENTRY_POINTS)
    (plugins / "rrl_clusterplugins.py").write_text(PLUGIN)
    (tmp / "sweep.toml").write_text(SWEEP)
    (tmp / "retry.toml").write_text(RETRY)
    # Ray's sockets live under --temp-dir, and a Unix socket's path has at most 107 bytes: a short folder.
    nodes = Path(tempfile.mkdtemp(prefix="rrl-ray-", dir="/tmp"))
    (tmp / "nodes").write_text(str(nodes))
    ray = ["--executor", "ray", "--address", f"127.0.0.1:{PORT}", "--workers", "2"]
    script = cluster_script(
        nodes,
        {
            "local": ["reproduce", str(tmp / "sweep.toml"), "--workers", "2", "--results", str(tmp / "local")],
            "ray": ["reproduce", str(tmp / "sweep.toml"), *ray, "--results", str(tmp / "ray")],
            "retry": ["reproduce", str(tmp / "retry.toml"), *ray, "--results", str(tmp / "retry")],
        },
        tmp,
    )
    env = {
        **os.environ,
        "PYTHONPATH": str(plugins),
        "RAY_AUTH_MODE": "token",  # a joining node and a driver given an address need it said
        "RAY_AUTH_TOKEN": secrets.token_hex(32),
    }
    done = subprocess.run(
        ["unshare", "-n", "-p", "-f", "--mount-proc", "sh", "-c", script], capture_output=True, text=True, env=env, cwd=tmp, timeout=420
    )
    shutil.rmtree(nodes, ignore_errors=True)  # Ray's session folders: logs, the unpacked code
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    yield tmp


def result(tmp: Path, name: str) -> tuple[int, str, str]:
    return int((tmp / f"{name}.rc").read_text()), (tmp / f"{name}.out").read_text(), (tmp / f"{name}.err").read_text()


def test_a_sweep_on_two_nodes_gives_the_local_tables_and_ships_the_code(cluster: Path) -> None:
    rc, out, err = result(cluster, "local")
    assert rc == 0, err
    rc, out, err = result(cluster, "ray")
    assert rc == 0, err
    assert "6 ran, 0 already complete, 0 failed" in out
    a, b = (table(cluster / d / "tables" / "two-nodes" / "runs.csv") for d in ("local", "ray"))
    assert a == b and len(a) == 6 and {r["status"] for r in a} == {"complete"}
    for row in a:
        ma, mb = (table(cluster / d / "runs" / row["run_id"] / "metrics.csv") for d in ("local", "ray"))
        assert ma == mb
    # The two `where` runs ran at once (2 s each, one CPU per node): one on each node, each importing
    # the harness package Ray unpacked into that node's temp folder, not the checkout's.
    nodes = Path((cluster / "nodes").read_text())
    where = [json.loads(p.read_text()) for p in sorted((cluster / "ray" / "runs").glob("where_*/where.json"))]
    assert len(where) == 2 and len({w["node"] for w in where}) == 2, where
    for w in where:
        shipped = Path(w["harness"]).resolve()
        assert not shipped.is_relative_to(REPO), w
        assert shipped.is_relative_to(nodes) and "runtime_resources" in shipped.parts, w
    # The copy has no .git: each run's provenance carries the driver's commit all the same.
    for row in a:
        spec = json.loads((cluster / "ray" / "runs" / row["run_id"] / "spec.json").read_text())
        assert spec["provenance"]["git_commit"] == provenance()["git_commit"] and spec["provenance"]["git_dirty"] is not None


def test_a_run_whose_worker_dies_is_retried_and_one_that_always_dies_fails_once_retries_are_spent(cluster: Path) -> None:
    from harness.runner import RAY_RETRIES

    rc, out, err = result(cluster, "retry")
    assert rc == 1, err
    assert "1 ran, 0 already complete, 1 failed" in out
    once, always = csv.DictReader((cluster / "retry" / "tables" / "retry" / "runs.csv").open())
    assert once["status"] == "complete" and once["error"] == ""
    run = cluster / "retry" / "runs" / once["run_id"]
    assert (run / "died").exists() and (run / "summary.json").exists() and not (run / "failed.json").exists()
    assert always["status"] == "failed"
    assert always["error"] == f"its Ray task failed (WorkerCrashedError) at each of {RAY_RETRIES + 1} tries"
    attempts = (cluster / "retry" / "runs" / always["run_id"] / "attempts").read_text().split()
    assert len(attempts) == RAY_RETRIES + 1 and len(set(attempts)) == len(attempts)  # a fresh worker each time


def test_an_address_where_nothing_listens_is_refused_in_seconds(tmp_path: Path) -> None:
    (tmp_path / "x.toml").write_text(RETRY.replace('"dies-once", "dies-always"', '"random"'))
    start = time.monotonic()
    out = cli(
        "reproduce",
        str(tmp_path / "x.toml"),
        "--executor",
        "ray",
        "--address",
        f"127.0.0.1:{PORT}",
        "--results",
        str(tmp_path / "r"),
        private_net=True,
    )
    assert out.returncode == 2 and f"nothing answers at 127.0.0.1:{PORT}" in out.stderr, out.stderr
    assert time.monotonic() - start < 60  # Ray alone retries for about a quarter of an hour
