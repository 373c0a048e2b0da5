"""`rrlbench estimate`: the scheduler it simulates, --cluster, the paces it reads from a store, and (slow)
its estimate of a small real sweep against the sweep's measured wall clock."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from synth import write_run

from conftest import cli
from harness import registry, runner
from harness.errors import InputError
from harness.estimate import Measured, estimate, fit, measure_command, pace_for
from harness.resolve import resolve
from harness.schedule import Cluster, Job, parse_cluster, simulate
from harness.spec import RunSpec, load_experiment

ONE_BY_TWO = Cluster(1, 2, 0, local=False)


def jobs(*runs: tuple[int, float]) -> list[Job]:
    return [Job(f"run{i}", cpus, seconds) for i, (cpus, seconds) in enumerate(runs)]


# ---------------------------------------------------------------- the scheduler


def test_two_one_cpu_runs_on_two_cpus_take_the_longer_one():
    assert simulate(jobs((1, 10.0), (1, 30.0)), ONE_BY_TWO) == 30.0
    assert simulate(jobs((1, 10.0), (1, 30.0), (1, 5.0)), ONE_BY_TWO) == 30.0  # the third starts when the first ends
    assert simulate(jobs((1, 10.0), (1, 10.0), (1, 10.0)), ONE_BY_TWO) == 20.0


def test_a_two_cpu_run_never_runs_beside_another_on_two_cpus():
    assert simulate(jobs((2, 10.0), (1, 5.0), (1, 5.0)), ONE_BY_TWO) == 15.0
    assert simulate(jobs((1, 5.0), (2, 10.0), (1, 5.0)), ONE_BY_TWO) == 15.0  # the later 1-CPU run goes beside the first
    assert simulate(jobs((2, 10.0), (2, 10.0)), Cluster(1, 3)) == 20.0


def test_a_run_bigger_than_every_node_is_refused_on_a_cluster_and_runs_alone_locally():
    says = r"^a run of .* reserves 3 CPUs \(its plugin's `resources`\), more than any node of the cluster has \(the largest: 2\)"
    with pytest.raises(InputError, match=says):
        simulate(jobs((3, 10.0)), ONE_BY_TWO)
    local = Cluster(1, 2, 0, local=True)
    assert simulate(jobs((3, 10.0), (1, 4.0), (1, 4.0)), local) == 14.0  # alone, then the two 1-CPU runs together
    assert simulate(jobs((1, 4.0), (3, 10.0)), local) == 14.0  # it waits for the node to be idle


def test_runs_spread_over_nodes_and_gpus_are_packed_too():
    assert simulate(jobs((2, 10.0), (2, 10.0), (2, 10.0), (2, 10.0)), Cluster(2, 2)) == 20.0
    assert simulate(jobs((2, 10.0), (2, 10.0), (2, 10.0), (2, 10.0)), Cluster(4, 2)) == 10.0
    gpu = [Job("a", 1, 10.0, 1.0), Job("b", 1, 10.0, 1.0), Job("c", 1, 10.0, 0.5), Job("d", 1, 10.0, 0.5)]
    assert simulate(gpu, Cluster(1, 16, 1)) == 30.0  # a whole GPU each, then the two halves together
    with pytest.raises(InputError, match="GPU"):
        simulate(gpu, Cluster(1, 16, 0))


# ---------------------------------------------------------------- --cluster


@pytest.mark.parametrize(
    "text, want",
    [
        ("4x16", Cluster(4, 16, 0, local=False)),
        ("1x16", Cluster(1, 16, 0, local=True)),
        ("1x16,1", Cluster(1, 16, 1, local=True)),
        (" 16 X 16 , 2 ", Cluster(16, 16, 2, local=False)),
    ],
)
def test_cluster_parsing(text, want):
    assert parse_cluster(text) == want


def test_cluster_parsing_takes_the_executor():
    assert parse_cluster("1x16", local=False) == Cluster(1, 16, 0, local=False)
    with pytest.raises(InputError, match="local pool runs on one machine"):
        parse_cluster("2x16", local=True)


@pytest.mark.parametrize("text", ["4x", "x16", "4x16x", "4x16,", "4x16,-1", "0x16", "4x0", "four x 16", "", "4x16,1,1", "4x99999"])
def test_malformed_clusters_are_one_sentence(text):
    with pytest.raises(InputError, match="--cluster"):
        parse_cluster(text)


# ---------------------------------------------------------------- paces


def test_fit_separates_start_up_from_pace_and_resists_a_slowed_run():
    xs = [1000.0, 1000.0, 4000.0, 4000.0, 8000.0]
    ys = [10 + 0.5 * x for x in xs]
    ys[1] *= 3  # one run on a busy machine
    fixed, per = fit(xs, ys)
    assert fixed == pytest.approx(10.0) and per == pytest.approx(0.5)
    assert fit([1000.0, 1100.0], [100.0, 120.0]) == (0.0, pytest.approx((0.1 + 120 / 1100) / 2))  # one budget: through 0
    assert fit(xs, ys, spread=False)[0] == 0.0


def measured(spec: RunSpec, steps: float, wall: float, episodes: float = 0.0, cpu: str = "AMD EPYC (AVX2)") -> Measured:
    return Measured("x", spec.to_dict(), "cpu", cpu, steps, episodes, wall)


def test_pace_comes_from_the_nearest_runs_and_per_worker():
    reg = registry.load()
    target = resolve(RunSpec("a3c", "cartpole", "dense", seed=5, steps=40000, config={"workers": 4}), reg)[0]
    same = resolve(RunSpec("a3c", "cartpole", "dense", seed=1, steps=40000, config={"workers": 4}), reg)[0]
    two = resolve(RunSpec("a3c", "cartpole", "dense", seed=1, steps=10000, config={"workers": 2}), reg)[0]
    other = resolve(RunSpec("a3c", "cartpole", "dense", seed=1, steps=10000, config={"workers": 1, "lr": 0.01}), reg)[0]
    # 2 workers: 10000 steps in 50 s, 100 env steps/s per worker; 4 workers the same pace: 40000 steps in 100 s
    pace = pace_for(target, [measured(two, 10000, 50.0), measured(other, 10000, 1000.0)])
    assert pace is not None and pace.basis == "the same config" and pace.rate == pytest.approx(100.0)
    assert pace.seconds(target) == pytest.approx(100.0)
    assert pace.seconds(target, cores=2) == pytest.approx(200.0)  # 4 workers sharing 2 cores
    assert pace.scaled_start_up(target)  # one budget measured, 5000 steps a worker, here 10000: said in a line
    nearest = pace_for(target, [measured(two, 10000, 50.0), measured(same, 40000, 300.0)])
    assert nearest is not None and nearest.basis == "the same spec but the seed" and nearest.seconds(target) == pytest.approx(300.0)
    assert not nearest.scaled_start_up(target)
    assert pace_for(target, [measured(other, 10000, 1000.0)]).basis == "every a3c run on cartpole"  # type: ignore[union-attr]
    assert pace_for(target, [measured(two, 10000, 50.0)], device="cuda") is None  # no GPU run measured
    assert "--set workers=4" in measure_command(target, Path("results"))


def test_an_episodes_budget_counts_the_steps_an_episode_takes_and_the_share_a_schedule_uses():
    reg = registry.load()
    target = resolve(RunSpec("bc-separate", "fetch-pick-place", "sparse", seed=3, episodes=2000), reg)[0]
    ran = resolve(RunSpec("bc-separate", "fetch-pick-place", "sparse", seed=0, episodes=1000), reg)[0]
    pace = pace_for(target, [measured(ran, 25000, 50.0, episodes=500)])  # stopped at half its budget, 50 steps an episode
    assert pace is not None and pace.used == 0.5 and pace.steps_per_episode == 50.0
    assert pace.seconds(target) == pytest.approx(2000 * 0.5 * 50 / 500)


# ---------------------------------------------------------------- a store, the command


def cartpole_store(root: Path, walls: dict[int, float], busy: dict[int, float] | None = None) -> list[RunSpec]:
    """fig11-lite's smoke runs of a3c on CartPole, seeds `walls` complete in `root` with those wall clocks
    (and CPU times `busy`, where given)."""
    reg = registry.load()
    exp = load_experiment("fig11-lite")
    specs = [resolve(s, reg)[0] for s in exp.runs("smoke", seeds=4) if s.algorithm == "a3c" and s.env == "cartpole"]
    for spec in specs:
        if spec.seed in walls:
            rows = [{"episode": 0, "env_step": 0, "wall_s": 1.0}, {"episode": 90, "env_step": 2000, "wall_s": walls[spec.seed]}]
            write_run(root, spec, rows, {"busy_s": busy[spec.seed]} if busy and spec.seed in busy else None)
    return specs


def test_a_pace_reads_a_runs_cpu_time_where_it_kept_one(tmp_path):
    """Two runs made on a busy machine (wall clock 60 s) whose own processes ran 20 s: the pace reads 20."""
    specs = cartpole_store(tmp_path, {0: 60.0, 1: 60.0}, busy={0: 20.0, 1: 20.0})
    got = estimate(specs, tmp_path, Cluster(1, 2, local=True), registry.load())
    assert [r.seconds for r in got.todo] == [pytest.approx(20.0)] * 2
    assert got.todo[0].pace is not None and got.todo[0].pace.by_cpu_time == 2
    out = cli("estimate", "fig11-lite", "--profile", "smoke", "--seeds", "4", "--results", str(tmp_path))
    assert "(by their CPU time)" in out.stdout, out.stdout
    mixed = cartpole_store(tmp_path / "mixed", {0: 60.0, 1: 60.0}, busy={0: 20.0})  # one run from before busy_s was kept
    pace = estimate(mixed, tmp_path / "mixed", Cluster(1, 2, local=True), registry.load()).todo[0].pace
    assert pace is not None and pace.by_cpu_time == 1 and pace.seconds(mixed[2]) == pytest.approx(40.0)  # the median of 20 and 60
    out = cli("estimate", "fig11-lite", "--profile", "smoke", "--seeds", "4", "--results", str(tmp_path / "mixed"))
    assert "(by their CPU time of 1, wall clock of 1)" in out.stdout, out.stdout


def test_estimate_skips_complete_runs_and_simulates_the_rest(tmp_path):
    specs = cartpole_store(tmp_path, {0: 20.0, 1: 30.0})  # 2000 steps, one worker: 2 CPUs reserved each
    got = estimate(specs, tmp_path, Cluster(1, 2, local=True), registry.load())
    assert got.skipped == 2 and len(got.todo) == 2 and not got.missing
    assert [r.seconds for r in got.todo] == [pytest.approx(25.0)] * 2
    assert got.wall_s == pytest.approx(50.0)  # 2 CPUs each on 2 CPUs: one after the other
    assert got.core_hours == pytest.approx(2 * 2 * 25.0 / 3600)
    assert estimate(specs, tmp_path, Cluster(2, 2), registry.load()).wall_s == pytest.approx(25.0)  # a node each
    assert estimate(specs, tmp_path, Cluster(1, 2, local=True), registry.load(), count_complete=True).wall_s == pytest.approx(100.0)
    nothing = estimate(specs, tmp_path / "empty", Cluster(1, 2, local=True), registry.load())
    assert len(nothing.missing) == 4 and nothing.wall_s == 0.0


def test_an_unfinished_run_costs_only_what_is_left_after_its_checkpoint(tmp_path):
    """Seed 2 stopped at 1000 of its 2000 steps with a checkpoint beside its metrics: the rerun resumes
    there, so half its time is counted. Seed 3 stopped there too but kept no checkpoint: it starts over."""
    specs = cartpole_store(tmp_path, {0: 20.0, 1: 30.0, 2: 12.0, 3: 12.0})
    for seed in (2, 3):
        folder = tmp_path / "runs" / runner.run_id(specs[seed])
        (folder / "summary.json").unlink()
        (folder / "metrics.csv").write_text("episode,env_step,wall_s\n0,0,1.0\n45,1000,12.0\n")
    (tmp_path / "runs" / runner.run_id(specs[2]) / "checkpoint.pt").write_bytes(b"weights")
    got = estimate(specs, tmp_path, Cluster(1, 2, local=True), registry.load())
    assert [(r.spec.seed, r.done, r.seconds) for r in got.todo] == [(2, 1000, pytest.approx(12.5)), (3, 0, pytest.approx(25.0))]
    everything = estimate(specs, tmp_path, Cluster(1, 2, local=True), registry.load(), count_complete=True)
    assert {r.done for r in everything.todo} == {0}  # --all: the sweep into an empty store
    out = cli("estimate", "fig11-lite", "--profile", "smoke", "--seeds", "4", "--only", "a3c", "--results", str(tmp_path))
    assert "2 x a3c on cartpole (dense), 2,000 steps: about 12 s to 25 s each" in out.stdout, out.stdout
    assert "(1 of them resume from their checkpoints, at 1,000 steps: only the rest is counted)" in out.stdout


def test_the_command_prints_the_runs_the_sweep_and_what_is_missing(tmp_path):
    cartpole_store(tmp_path, {0: 20.0, 1: 30.0})
    out = cli("estimate", "fig11-lite", "--profile", "smoke", "--seeds", "4", "--cluster", "2x2", "--results", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert "2 already complete" in out.stdout
    assert "2 x a3c on cartpole (dense), 2,000 steps: about 25 s each, reserving 2 CPUs" in out.stdout
    assert "from 2 run(s) of the same spec but the seed on an unrecorded CPU" in out.stdout  # synthetic runs name none
    assert "no pace" in out.stdout and "measure one: rrlbench run a3c-icm --env cartpole" in out.stdout
    assert "2 x 2 CPUs (Ray)" in out.stdout and "runs have no pace and are left out" in out.stdout
    only = cli("estimate", "fig11-lite", "--profile", "smoke", "--seeds", "4", "--only", "a3c", "--results", str(tmp_path))
    assert only.returncode == 0 and "2 x a3c on cartpole" in only.stdout, only.stdout
    assert "a3c-icm" not in only.stdout and "random" not in only.stdout  # the runs reproduce --only a3c would run, no others


TOO_BIG_FOR_4X16 = "reserves 17 CPUs (its plugin's `resources`), more than any node of the cluster has (the largest: 16)"


@pytest.mark.parametrize(
    "args, says",
    [
        (["fig13"], "unknown experiment 'fig13'"),
        (["fig12", "--profile", "nope"], "has no profile 'nope'"),
        (["fig12", "--cluster", "4x16x"], "--cluster expects NODESxCPUS"),
        (["fig11", "--profile", "thesis", "--cluster", "4x16"], TOO_BIG_FOR_4X16),
        (["fig12", "--device", "cuda", "--cluster", "1x16"], "--device cuda needs GPUs"),
        (["fig12", "--executor", "local", "--cluster", "2x16"], "local pool runs on one machine"),
        (["fig12", "--only", "ddpg"], "--only ddpg: the quick profile of fig12 runs no such algorithm"),
    ],
)
def test_bad_input_is_one_sentence_and_exit_2(tmp_path, args, says):
    out = cli("estimate", *args, "--results", str(tmp_path))
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.count("\n") == 1 and says in out.stderr, out.stderr


# ---------------------------------------------------------------- against a real sweep

CHECKED = """
name = "estimate-check"
description = "a small real sweep: bc-e2e on Fetch, whose estimate is set against its wall clock"
seeds = 2
default_profile = "short"

[[grid]]
algorithms = ["bc-e2e"]
env = "fetch-pick-place"
rewards = ["sparse"]

[profiles.short]
episodes = {short}
eval_every = 20
eval_episodes = 5

[profiles.long]
episodes = {long}
eval_every = 20
eval_episodes = 5

[profiles.check]
seeds = 4
episodes = {check}
eval_every = 20
eval_episodes = 5
"""


@pytest.mark.slow
@pytest.mark.alone
def test_the_estimate_of_a_real_sweep_is_within_a_quarter_of_its_wall_clock(tmp_path):
    """Paces measured by a first sweep (two budgets), then a sweep of other seeds and another budget
    estimated before it runs and timed: the estimate within 25% of the measured wall clock. The paces
    read the runs' CPU time, which predicts idle cores: like every timing, run it on an otherwise idle
    machine (marked `alone`: `nox -s slow` runs it by itself, after the other slow tests; beside another xdist
    worker it can fail)."""
    path = tmp_path / "check.toml"
    path.write_text(CHECKED.format(short=20, long=80, check=60))
    exp, reg, root = load_experiment(str(path)), registry.load(), tmp_path / "store"
    for profile in ("short", "long"):
        runner.sweep([resolve(s, reg)[0] for s in exp.runs(profile)], str(root), workers=2, progress=False)
    specs = [resolve(s, reg)[0] for s in exp.runs("check")]  # seeds 0-3 of 60 episodes: none stored yet
    planned = estimate(specs, root, Cluster(1, 2, local=True), reg)
    assert not planned.missing and planned.skipped == 0 and len(planned.todo) == 4
    start = time.perf_counter()
    outcomes = runner.sweep(specs, str(root), workers=2, progress=False)
    wall = time.perf_counter() - start
    assert {o.status for o in outcomes} == {"done"}
    assert abs(planned.wall_s - wall) <= 0.25 * wall, f"estimated {planned.wall_s:.1f} s, measured {wall:.1f} s"
