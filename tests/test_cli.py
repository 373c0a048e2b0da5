"""The CLI in real processes: the contract of docs/design.md, "CLI", and every bad-input path."""

import csv
import json

import pytest

from conftest import cli, tree_digest, without_clock


def summary_of(results, run_id):
    return json.loads((results / "runs" / run_id / "summary.json").read_text())


def only_run(results):
    (folder,) = (results / "runs").iterdir()
    return folder


def test_expert_succeeds_and_rerun_does_no_work(tmp_path):
    res = tmp_path / "results"
    args = ["run", "expert", "--env", "fetch-pick-place", "--seed", "0", "--episodes", "100", "--results", str(res)]
    first = cli(*args)
    assert first.returncode == 0, first.stderr
    assert "success_rate=1.000" in first.stdout
    folder = only_run(res)
    assert summary_of(res, folder.name)["success_rate"] == 1.0
    before = tree_digest(res)
    again = cli(*args)
    assert again.returncode == 0
    assert again.stdout.startswith("already complete, nothing to do:") and folder.name in again.stdout
    assert tree_digest(res) == before


def test_random_is_near_zero_and_deterministic(tmp_path):
    outs = []
    for name in ("a", "b"):
        res = tmp_path / name
        done = cli(
            "run", "random", "--env", "fetch-pick-place", "--reward", "dense", "--seed", "4", "--episodes", "30", "--results", str(res)
        )
        assert done.returncode == 0, done.stderr
        outs.append(only_run(res))
    a, b = outs
    assert a.name == b.name
    sa, sb = (json.loads((f / "summary.json").read_text()) for f in outs)
    assert sa["success_rate"] <= 0.1
    assert without_clock(sa) == without_clock(sb)
    rows = [list(csv.DictReader((f / "metrics.csv").open())) for f in outs]
    strip = [[{k: v for k, v in r.items() if k != "wall_s"} for r in rs] for rs in rows]
    assert strip[0] == strip[1] and len(strip[0]) == 3


def test_list_shows_plugins_and_experiments():
    out = cli("list", "--json", plugins=True)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert {"expert", "random", "counter"} <= set(data["algorithms"])
    assert "broken" in data["broken_plugins"]
    assert data["envs"]["fetch-pick-place"]["rewards"] == ["sparse", "dense"]
    assert "references" in data["experiments"]


@pytest.fixture(scope="module")
def store_with_a_run(tmp_path_factory):
    """One store for the module's bad-input tests: each checks it left the store as it found it."""
    res = tmp_path_factory.mktemp("store") / "results"
    done = cli("run", "counter", "--env", "fetch-pick-place", "--results", str(res), plugins=True)
    assert done.returncode == 0, done.stderr
    return res


BAD = [
    (["run", "nope", "--env", "fetch-pick-place"], "unknown algorithm 'nope'; known algorithms:"),
    (
        ["run", "counter", "--env", "moon"],
        "unknown env 'moon'; known envs: cartpole, fetch-pick-place, fetch-push, fetch-reach, frozen-lake, mario-1-1, mountain-car",
    ),
    (["run", "counter", "--env", "fetch-pick-place", "--reward", "soggy"], "unknown reward 'soggy'"),
    (["run", "counter", "--env", "fetch-pick-place", "--reward", "dense"], "does not support reward 'dense'"),
    (["run", "counter", "--env", "fetch-pick-place", "--episodes", "0"], "must be positive"),
    (["run", "counter", "--env", "fetch-pick-place", "--episodes", "-5"], "must be positive"),
    (["run", "counter", "--env", "fetch-pick-place", "--episodes", "5", "--steps", "5"], "not allowed with argument"),
    (["run", "counter", "--env", "fetch-pick-place", "--set", "speed=3"], "unknown config key 'speed'"),
    (["run", "counter", "--env", "fetch-pick-place", "--set", "lr=fast"], "expects float"),
    (["run", "counter", "--env", "fetch-pick-place", "--set", "lr"], "KEY=VALUE"),
    (["run", "broken", "--env", "fetch-pick-place"], "failed to load"),
    (["reproduce", "fig99"], "unknown experiment 'fig99'"),
    (["reproduce", "references", "--profile", "huge"], "has no profile 'huge'"),
    (["reproduce", "missing.toml"], "does not exist"),
    (["reproduce", "references", "--seeds", "0"], "must be positive"),
    (["frobnicate"], "invalid choice"),
]


@pytest.mark.parametrize("args, message", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_is_one_sentence_exit_2_and_changes_nothing(store_with_a_run, args, message):
    before = tree_digest(store_with_a_run)
    out = cli(*args, "--results", str(store_with_a_run), plugins=True) if args != ["frobnicate"] else cli(*args, plugins=True)
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert message in out.stderr
    assert "Traceback" not in out.stderr and out.stderr.count("\n") == 1
    assert out.stdout == ""
    assert tree_digest(store_with_a_run) == before


@pytest.mark.parametrize(
    "text, message",
    [
        ("name = [", "is not valid TOML"),
        ('name = "x"\nprofiles = {}\n[[grid]]\nalgorithms=["expert"]\nenv="fetch-pick-place"\nrewards=["sparse"]', "defines no profiles"),
    ],
)
def test_malformed_experiment_file(store_with_a_run, tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    before = tree_digest(store_with_a_run)
    out = cli("reproduce", str(path), "--results", str(store_with_a_run))
    assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr
    assert tree_digest(store_with_a_run) == before


def test_experiment_naming_an_unknown_algorithm_runs_nothing(store_with_a_run, tmp_path):
    path = tmp_path / "exp.toml"
    path.write_text(
        'name = "x"\n[[grid]]\nalgorithms = ["counter", "nope"]\nenv = "fetch-pick-place"\nrewards = ["sparse"]\n'
        "[profiles.quick]\nepisodes = 2\n"
    )
    before = tree_digest(store_with_a_run)
    out = cli("reproduce", str(path), "--results", str(store_with_a_run), plugins=True)
    assert out.returncode == 2 and "unknown algorithm 'nope'" in out.stderr
    assert tree_digest(store_with_a_run) == before


def test_unwritable_results_folder(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    for target in (blocker, blocker / "sub"):
        out = cli("run", "expert", "--env", "fetch-pick-place", "--episodes", "1", "--results", str(target))
        assert out.returncode == 2 and "is not writable" in out.stderr and "Traceback" not in out.stderr
    assert blocker.read_text() == "not a folder"


def test_sweep_goes_on_past_a_failing_run(tmp_path):
    exp = tmp_path / "flaky.toml"
    exp.write_text(
        'name = "flaky-sweep"\nseeds = 3\n[[grid]]\nalgorithms = ["flaky"]\nenv = "fetch-pick-place"\nrewards = ["sparse"]\n'
        "[profiles.quick]\nepisodes = 2\n"
    )
    res = tmp_path / "results"
    out = cli("reproduce", str(exp), "--workers", "2", "--results", str(res), plugins=True)
    assert out.returncode == 1, out.stderr
    rows = list(csv.DictReader((res / "tables" / "flaky-sweep" / "runs.csv").open()))
    assert [(r["seed"], r["status"]) for r in rows] == [("0", "complete"), ("1", "failed"), ("2", "complete")]
    assert "seed 1 always fails" in rows[1]["error"] and rows[0]["success_rate"] == "1.0"
    failed = json.loads((res / "runs" / rows[1]["run_id"] / "failed.json").read_text())
    assert "RuntimeError" in failed["error"] and "Traceback" in failed["traceback"]
    assert not (res / "runs" / rows[1]["run_id"] / "summary.json").exists()
    finished = tree_digest(res / "runs" / rows[0]["run_id"])

    again = cli("reproduce", str(exp), "--workers", "2", "--results", str(res), plugins=True)
    assert again.returncode == 1
    assert "0 ran, 2 already complete, 1 failed" in again.stdout
    assert tree_digest(res / "runs" / rows[0]["run_id"]) == finished


def test_no_run_tables_what_is_stored_and_runs_nothing(tmp_path):
    exp = tmp_path / "flaky.toml"
    exp.write_text(
        'name = "flaky-sweep"\nseeds = 3\n[[grid]]\nalgorithms = ["flaky"]\nenv = "fetch-pick-place"\nrewards = ["sparse"]\n'
        "[profiles.quick]\nepisodes = 2\n"
    )
    res = tmp_path / "results"
    empty = cli("reproduce", str(exp), "--no-run", "--results", str(res), plugins=True)
    assert empty.returncode == 0 and "0 ran, 0 already complete, 0 failed, 3 pending" in empty.stdout
    assert not any((res / "runs").iterdir())
    table = res / "tables" / "flaky-sweep" / "runs.csv"
    assert [r["status"] for r in csv.DictReader(table.open())] == ["pending"] * 3

    assert cli("reproduce", str(exp), "--workers", "1", "--results", str(res), plugins=True).returncode == 1
    runs = tree_digest(res / "runs")
    status = cli("reproduce", str(exp), "--no-run", "--results", str(res), plugins=True)
    assert status.returncode == 1 and "0 ran, 2 already complete, 1 failed" in status.stdout
    assert [r["status"] for r in csv.DictReader(table.open())] == ["complete", "failed", "complete"]
    assert tree_digest(res / "runs") == runs


def test_only_runs_the_named_algorithms_runs_and_tables_the_whole_profile(tmp_path):
    """fig12's thesis seeds of ddpg-her run apart from its BC runs: `--only ddpg-her` runs those and
    nothing else, and the profile's table still lists every run, the rest as the store holds them."""
    res = tmp_path / "results"
    only = ("reproduce", "fig12", "--profile", "smoke", "--seeds", "1", "--only", "ddpg-her", "--workers", "1", "--no-report")
    out = cli(*only, "--results", str(res))
    assert out.returncode == 0, out.stderr
    assert "1 ran, 0 already complete, 0 failed" in out.stdout
    assert [p.name.split("_")[0] for p in (res / "runs").iterdir()] == ["ddpg-her"]
    rows = list(csv.DictReader((res / "tables" / "fig12" / "runs.csv").open()))
    assert len(rows) == 6 and {r["status"] for r in rows if r["algorithm"] == "ddpg-her"} == {"complete"}
    assert {r["status"] for r in rows if r["algorithm"] != "ddpg-her"} == {"pending"}
    bad = cli("reproduce", "fig12", "--profile", "smoke", "--only", "ddpg", "--results", str(res))
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "Traceback" not in bad.stderr
    assert "--only ddpg: the smoke profile of fig12 runs no such algorithm (it runs bc-e2e, ddpg-her," in bad.stderr
