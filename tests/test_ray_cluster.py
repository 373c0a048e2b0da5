"""The Ray executor on a real two-node cluster: a head and a worker node on this machine, on loopback.

Everything runs in one script in namespaces of its own (`unshare -n -p -f --mount-proc`): a network
with only loopback up, so the nodes talk over 127.0.0.1 and every port is free; and its own process
ids, so `ray stop` stops this cluster's processes only (and the kernel ends any left when it exits).
The cluster uses Ray's token authentication with a throwaway token, as a real one would. A second
cluster, of 2-CPU nodes each in a mount namespace of its own with an empty tmpfs over the results
folder, is a cluster without a shared folder.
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

from conftest import CLOCK, cli, private_net_available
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
import dataclasses, json, os, sys, time
from dataclasses import dataclass
from algorithms import a3c
from harness.plugin import Algorithm

@dataclass(frozen=True)
class Config:
    delay: float = 2.0

def count(ctx):
    for ep in range(1, ctx.spec.episodes + 1):
        ctx.log(episode=ep, env_step=ep * 50, success_rate=(ctx.spec.seed + ep) / 100)
    return {"episodes": ctx.spec.episodes, "env_steps": ctx.spec.episodes * 50, "success_rate": (ctx.spec.seed + ctx.spec.episodes) / 100}

def record(ctx, start):
    # where.json: the Ray node, the resources Ray assigned the task, its process, the harness it imported,
    # the run folder it wrote into and when it ran.
    ray = sys.modules.get("ray")
    context = ray.get_runtime_context() if ray is not None and ray.is_initialized() else None
    node = context.get_node_id() if context is not None else None
    resources = context.get_assigned_resources() if context is not None else None
    doc = {"node": node, "resources": resources, "pid": os.getpid(), "harness": sys.modules["harness"].__file__}
    doc |= {"run_dir": str(ctx.run_dir), "start": start, "end": time.time()}
    (ctx.run_dir / "where.json").write_text(json.dumps(doc))

def where(ctx):
    start = time.time()
    time.sleep(ctx.config.delay)  # long enough that both nodes are busy at once
    record(ctx, start)
    return count(ctx)

def a3c_where(ctx):
    start = time.time()
    figures = a3c.train(ctx)
    record(ctx, start)
    return figures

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
A3C_WHERE = dataclasses.replace(a3c.A3C, name="a3c-where", train=a3c_where)  # a3c, its resources included
"""
ENTRY_POINTS = "[rrlbench.algorithms]\n" + "".join(
    f"{n} = rrl_clusterplugins:{n.upper().replace('-', '_')}\n" for n in ("where", "dies-once", "dies-always", "a3c-where")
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
# Without a shared folder: a 1-worker A3C run (2 CPUs: its worker and its evaluating process) beside
# 1-CPU runs, on two nodes of 2 CPUs that do not see the results folder; and a temporal-cortex run,
# which needs a bc-separate-freeze run's checkpoint (run first, in a wave of its own, on some node).
NO_SHARED = """name = "no-shared"
seeds = 4
[[grid]]
algorithms = ["a3c-where"]
env = "cartpole"
rewards = ["dense"]
[[grid]]
algorithms = ["where", "temporal-cortex"]
env = "fetch-pick-place"
rewards = ["sparse"]
[profiles.quick]
episodes = 4
eval_every = 2
[profiles.quick.algorithms]
a3c-where = { seeds = 1, steps = 2000, eval_every = 1000, eval_episodes = 1, config = { workers = 1 } }
where = { config = { delay = 3.0 } }
[profiles.quick.algorithms.temporal-cortex]
seeds = 1
eval_episodes = 2
config = { workers = 1, bc_approach_episodes = 4, bc_manipulate_episodes = 2, bc_retract_episodes = 2 }
"""
TOO_BIG = NO_SHARED.replace('name = "no-shared"', 'name = "too-big"')


def table(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k not in CLOCK} for row in csv.DictReader(path.open())]


def cluster_script(nodes: Path, phases: list[tuple[int, Path | None, dict[str, list[str]]]], out: Path) -> str:
    """For each phase (CPUs a node, a folder the nodes must not see or None, sweeps): start a head and a
    worker node (127.0.0.1 only, each with a temp folder of its own under `nodes`, as on two machines;
    with a hidden folder each node in a mount namespace of its own with an empty tmpfs over that folder,
    as on machines without the driver's disk), run `rrlbench ARGS` for each sweep (its stdout, stderr and
    exit status to out/NAME.out, .err, .rc), and stop Ray; and stop it whatever happened."""
    ray, q = shlex.quote(str(RAY)), shlex.quote
    lines = [
        "ip link set lo up || exit 1",
        f"trap '{ray} stop --force >/dev/null 2>&1' EXIT",
    ]
    for i, (cpus, hidden, sweeps) in enumerate(phases):
        node = f"--node-ip-address 127.0.0.1 --num-cpus {cpus} --disable-usage-stats"
        head = f"{ray} start --head --port {PORT} {node} --include-dashboard=false --temp-dir {q(str(nodes / f'head{i}'))}"
        worker = f"{ray} start --address 127.0.0.1:{PORT} {node} --temp-dir {q(str(nodes / f'worker{i}'))}"
        if hidden is not None:
            lines.append(f"mkdir -p {q(str(hidden))} || exit 1")
            head, worker = (f"unshare -m sh -c {q(f'mount -t tmpfs tmpfs {q(str(hidden))} && exec {start}')}" for start in (head, worker))
        lines += [f"{head} || exit 1", f"{worker} || exit 1"]
        for name, args in sweeps.items():
            command = shlex.join([sys.executable, "-m", "harness.cli", *args])
            to = out / name
            lines.append(f"{command} >{q(f'{to}.out')} 2>{q(f'{to}.err')}; echo $? >{q(f'{to}.rc')}")
        lines.append(f"{ray} stop --force >/dev/null 2>&1")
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
    (tmp / "no-shared.toml").write_text(NO_SHARED)
    (tmp / "too-big.toml").write_text(TOO_BIG)
    script = cluster_script(
        nodes,
        [
            (
                1,
                None,
                {
                    "local": ["reproduce", str(tmp / "sweep.toml"), "--workers", "2", "--results", str(tmp / "local")],
                    "ray": ["reproduce", str(tmp / "sweep.toml"), *ray, "--results", str(tmp / "ray")],
                    "retry": ["reproduce", str(tmp / "retry.toml"), *ray, "--results", str(tmp / "retry")],
                    "too-big": ["reproduce", str(tmp / "too-big.toml"), *ray, "--results", str(tmp / "too-big")],
                    "no-shared-local": ["reproduce", str(tmp / "no-shared.toml"), "--workers", "2", "--results", str(tmp / "ns-local")],
                },
            ),
            (2, tmp / "ns-ray", {"no-shared": ["reproduce", str(tmp / "no-shared.toml"), *ray, "--results", str(tmp / "ns-ray")]}),
        ],
        tmp,
    )
    env = {
        **os.environ,
        "PYTHONPATH": str(plugins),
        "RAY_AUTH_MODE": "token",  # a joining node and a driver given an address need it said
        "RAY_AUTH_TOKEN": secrets.token_hex(32),
    }
    # The timeout is a net for a hang, not a speed check: the script took 8 min (478 s) on 2 cores beside
    # another test process and two training runs at nice 19.
    done = subprocess.run(
        ["unshare", "-n", "-p", "-f", "--mount-proc", "sh", "-c", script], capture_output=True, text=True, env=env, cwd=tmp, timeout=1200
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
    from harness.ray_executor import RAY_RETRIES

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


def test_a_run_bigger_than_every_node_is_refused_before_the_sweep_starts(cluster: Path) -> None:
    rc, out, err = result(cluster, "too-big")
    assert rc == 2, err
    line = err.strip().splitlines()[-1]
    assert line.startswith("rrlbench: error: run a3c-where_cartpole_dense_s0_"), err
    why = "more than any node of the cluster has (the largest: 1); use larger nodes or fewer workers"
    assert line.endswith(f"reserves 2 CPUs (its plugin's `resources`), {why}"), err
    assert not (cluster / "too-big" / "runs").exists() or not any((cluster / "too-big" / "runs").iterdir())


def spans(runs: list[dict]) -> list[tuple[float, float, str, float]]:
    return [(w["start"], w["end"], w["node"], w["resources"]["CPU"]) for w in runs]


def test_without_a_shared_folder_runs_hold_their_cpus_and_come_back_to_the_drivers_store(cluster: Path) -> None:
    from harness.store import Store

    rc, out, err = result(cluster, "no-shared-local")
    assert rc == 0, err
    rc, out, err = result(cluster, "no-shared")
    assert rc == 0, err
    assert "6 ran, 0 already complete, 0 failed" in out
    a, b = (table(cluster / d / "tables" / "no-shared" / "runs.csv") for d in ("ns-local", "ns-ray"))
    assert a == b and len(a) == 6 and {r["status"] for r in a} == {"complete"}
    store = Store(cluster / "ns-ray")
    local = sorted(p.name for p in (cluster / "ns-local" / "runs").iterdir())
    assert sorted(p.name for p in store.runs.iterdir()) == local and len(local) == 7  # the cortex's BC run too
    for rid in local:  # every run folder arrived whole in the driver's store, the plugins' own files with it
        assert store.summary(rid) is not None, store.verify(rid)
        assert table(cluster / "ns-local" / "runs" / rid / "metrics.csv") == table(store.run_dir(rid) / "metrics.csv")
        own = {p.name for p in (cluster / "ns-local" / "runs" / rid).iterdir()} - {"where.json"}
        assert own <= {p.name for p in store.run_dir(rid).iterdir()}, rid  # checkpoints, the cortex's sequences.json
    (cortex,) = [r for r in a if r["algorithm"] == "temporal-cortex"]
    behaviours = json.loads((store.run_dir(cortex["run_id"]) / "summary.json").read_text())["behaviours"]
    assert behaviours.startswith("run bc-separate-freeze_") and (store.run_dir(behaviours[4:]) / "checkpoint.pt").is_file()
    assert not (cluster / "ns-ray" / ".rrlbench-driver").exists()  # the sweep's marker is gone with it
    where = {p.parent.name: json.loads(p.read_text()) for p in (cluster / "ns-ray" / "runs").glob("*/where.json")}
    for w in where.values():  # each ran in a store of its node's own: the nodes do not see --results
        assert "rrlbench-node-" in w["run_dir"] and not w["run_dir"].startswith(str(cluster)), w
    (a3c,) = [w for rid, w in where.items() if rid.startswith("a3c-where_")]
    ones = [w for rid, w in where.items() if rid.startswith("where_")]
    assert a3c["resources"] == {"CPU": 2.0}, a3c  # its Hogwild worker and its evaluating process
    assert len(ones) == 4 and all(w["resources"] == {"CPU": 1.0} for w in ones), ones
    # While it ran, its node was full: the 1-CPU runs beside it ran on the other node, and some did.
    beside = [w for w in ones if w["start"] < a3c["end"] and a3c["start"] < w["end"]]
    assert beside and all(w["node"] != a3c["node"] for w in beside), (a3c, ones)
    for start, _, node, _ in spans([a3c, *ones]):  # no node ever held more than its 2 CPUs
        assert sum(c for s, e, n, c in spans([a3c, *ones]) if n == node and s <= start < e) <= 2, (a3c, ones)
    # The display (a log, not a terminal) showed every run, each when its folder came back.
    assert err.count("finish ") == 7 and "Traceback" not in err, err
