"""Sweep throughput through the CLI: 1 and 2 local workers, and Ray (on loopback) with 1 and 2.

Runs of 100 expert episodes (about 7 s each here): long enough that the fixed cost of a sweep
(spawning the pool's workers, each importing torch and MuJoCo: about 4 s) weighs as it does in a
real sweep, whose runs last minutes. The report `reproduce` ends with is skipped (--no-report).
"""

import itertools

import pytest

from conftest import cli, private_net_available

from .conftest import record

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

    def sweep():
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

    benchmark.pedantic(sweep, rounds=2, warmup_rounds=0)
    record(benchmark, f"sweep_{executor}_{workers}", RUNS)
