"""Sweep throughput through the CLI: 1 and 2 local workers, and Ray (on loopback) with 1 and 2.

Runs of 100 expert episodes (about 6 s each here), so that the fixed cost of a sweep (the CLI
loading the plugins while the pool's fork server imports torch and MuJoCo: about 4 s) weighs
far more than in a real sweep, whose runs last minutes. The report `reproduce` ends with is skipped (--no-report).
"""

import itertools

import pytest

from conftest import cli, private_net_available

from .conftest import BaseBeforeEachRound, record

pytestmark = pytest.mark.bench
RUNS = 6
SWEEP = f"""name = "bench-sweep"
seeds = {RUNS}
[[grid]]
algorithms = ["expert"]
env = "fetch-pick-place"
rewards = ["sparse"]
[profiles.quick]
episodes = 100
"""


@pytest.mark.parametrize("executor, workers", [("local", 1), ("local", 2), ("ray", 1), ("ray", 2)])
def test_sweep_throughput(benchmark, tmp_path, executor, workers):
    if executor == "ray":
        pytest.importorskip("ray")
        if not private_net_available():
            pytest.skip("needs `unshare -n` to keep Ray on loopback")
    exp = tmp_path / "sweep.toml"
    exp.write_text(SWEEP)
    fresh = (str(tmp_path / f"store{i}") for i in itertools.count())

    def sweep(executor: str = executor, workers: int = workers) -> None:
        out = cli(
            "reproduce",
            str(exp),
            "--workers",
            str(workers),
            "--executor",
            executor,
            "--results",
            next(fresh),
            "--no-report",
            private_net=executor == "ray",
        )
        assert out.returncode == 0, out.stderr

    # 2 local workers against 1: each round after a 1-worker sweep of its own (conftest's BaseBeforeEachRound)
    paired = BaseBeforeEachRound(lambda: sweep("local", 1), RUNS, "sweep_local_1") if (executor, workers) == ("local", 2) else None
    benchmark.pedantic(sweep, rounds=2, warmup_rounds=0, setup=paired)
    record(benchmark, f"sweep_{executor}_{workers}", RUNS, paired)
