"""`rrlbench compare` on synthetic stores with known differences, the tolerance schema, and `regress`."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from synth import FIG11, SYNTHETIC_FIG11, fig11_store

from conftest import cli, tree_digest
from harness.errors import InputError
from harness.spec import load_experiment, parse_experiment

REPO = Path(__file__).parent.parent
CANDIDATE = {
    **FIG11,
    ("a3c", "dense"): [0.53, 0.6, 0.7, 0.65],  # s0 +0.03: within the 0.05 tolerance; s3 only in the candidate
    ("a3c", "sparse"): [0.2, 0.41, 0.22],  # s1 +0.2: moved
    ("random", "none"): [0.2, 0.21, 0.23],  # s2 differs: random is exact, so changed
    ("a3c-icm", "none"): [0.45, 0.5, None],  # s2 only in the baseline
}


def rows_of(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    root = tmp_path_factory.mktemp("cmp")
    return fig11_store(root / "base"), fig11_store(root / "cand", CANDIDATE)


def test_known_differences_give_exactly_the_expected_verdicts(stores, tmp_path):
    base, cand = stores
    done = cli("compare", str(base), str(cand), str(SYNTHETIC_FIG11), "--out", str(tmp_path))
    assert done.returncode == 1, done.stderr
    assert "MOVED" in done.stdout.splitlines()[-1]
    rows = rows_of(tmp_path / "synthetic-fig11.csv")
    verdicts = {(r["algorithm"], r["reward"], r["seed"], r["metric"]): r["verdict"] for r in rows if r["verdict"] != "same"}
    assert verdicts == {
        ("a3c", "dense", "0", "progress_mean"): "within tolerance",
        ("a3c", "dense", "0", "progress_max"): "within tolerance",
        ("a3c", "dense", "3", ""): "only in candidate",
        ("a3c", "sparse", "1", "progress_mean"): "moved",
        ("a3c", "sparse", "1", "progress_max"): "moved",
        ("random", "none", "2", "progress_mean"): "changed",
        ("random", "none", "2", "progress_max"): "changed",
        ("random", "none", "2", "all figures and metrics.csv"): "changed",
        ("a3c-icm", "none", "2", ""): "only in baseline",
    }
    by = {(r["algorithm"], r["reward"], r["seed"], r["metric"]): r for r in rows}
    moved = by[("a3c", "sparse", "1", "progress_mean")]
    # stored at full precision (the difference is 0.41 - 0.21 as a float)
    assert (moved["baseline"], moved["candidate"], moved["difference"], moved["tolerance"]) == ("0.21", "0.41", repr(0.41 - 0.21), "0.05")
    # the baseline cell's Student-t interval, 0.21 +- 4.303 x 0.01 / sqrt(3)
    low, high = (float(moved[k]) for k in ("baseline_ci_low", "baseline_ci_high"))
    assert (low, high, moved["outside_interval"]) == (pytest.approx(0.1852, abs=1e-4), pytest.approx(0.2348, abs=1e-4), "yes")
    assert by[("a3c", "dense", "0", "progress_mean")]["outside_interval"] == "no"
    ident = {(r["algorithm"], r["seed"]): r["bit_identical"] for r in rows if r["metric"] == "all figures and metrics.csv"}
    assert ident[("random", "0")] == "yes" and ident[("random", "2")] == "no"
    assert by[("a3c", "dense", "1", "progress_mean")]["bit_identical"] == ""  # multi-process: not expected
    assert list(rows[0]) == [
        "algorithm", "env", "reward", "seed", "budget_unit", "budget", "metric", "baseline", "candidate", "difference", "tolerance",
        "baseline_ci_low", "baseline_ci_high", "outside_interval", "same_spec", "bit_identical", "verdict", "note",
    ]  # fmt: skip
    assert (tmp_path / "synthetic-fig11.md").read_text().startswith("| algorithm | env |")


def test_within_tolerance_and_one_sided_runs_exit_0_unless_strict(stores, tmp_path):
    base, _ = stores
    cand = fig11_store(tmp_path / "cand", {**FIG11, ("a3c", "dense"): [0.53, 0.6, 0.7, 0.65]})
    args = ["compare", str(base), str(cand), str(SYNTHETIC_FIG11), "--out", str(tmp_path / "t")]
    assert cli(*args).returncode == 0
    assert cli(*args, "--strict").returncode == 1
    same = cli("compare", str(base), str(base), str(SYNTHETIC_FIG11), "--out", str(tmp_path / "t"), "--strict")
    assert same.returncode == 0 and "18 runs compared" in same.stdout


def test_bad_input_is_one_sentence(stores, tmp_path):
    base, _ = stores
    (tmp_path / "empty" / "runs").mkdir(parents=True)
    for other, message in ((tmp_path / "nowhere", "is not a results folder"), (tmp_path / "empty", "no complete runs in common")):
        done = cli("compare", str(base), str(other), "--out", str(tmp_path / "t"))
        assert done.returncode == 2 and message in done.stderr and done.stderr.count("\n") == 1, done.stderr
    done = cli("compare", str(base), str(base), "fig12", "--out", str(tmp_path / "t"))
    assert done.returncode == 2 and "no complete runs in common" in done.stderr


def test_tolerances_are_read_from_the_experiment_file():
    tol = load_experiment(str(SYNTHETIC_FIG11)).tolerances
    assert tol.approximate == ("a3c", "a3c-icm") and tol.tolerance("progress_mean") == 0.05 and tol.tolerance("other") == 0.0
    assert load_experiment("fig12").tolerances.approximate == () and "wall_s" in load_experiment("fig12").tolerances.ignore
    text = (SYNTHETIC_FIG11).read_text()
    with pytest.raises(InputError, match="unknown key 'tolerence'"):
        parse_experiment(text.replace("default = 0.0", "tolerence = 0.0"), "t")
    with pytest.raises(InputError, match="must be a number >= 0"):
        parse_experiment(text.replace("progress_mean = 0.05", "progress_mean = -1"), "t")


TINY = """
name = "tiny"
seeds = 1
[[grid]]
algorithms = ["bc-e2e"]
env = "fetch-pick-place"
rewards = ["sparse"]
[profiles.smoke]
episodes = 4
eval_every = 2
eval_episodes = 2
"""


def regress(*args: str, pythonpath: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(str(p) for p in (pythonpath, REPO, env.get("PYTHONPATH")) if p)
    # Run outside the repository: `python -m` puts the working folder first on the path.
    cwd = Path(args[args.index("--golden") + 1]).parent
    return subprocess.run([sys.executable, "-m", "harness.regress", *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=600)


@pytest.mark.slow
def test_regress_fails_when_a_bc_plugin_learning_rate_changes(tmp_path):
    exp = tmp_path / "tiny.toml"
    exp.write_text(TINY)
    golden = tmp_path / "golden"
    other = golden / "runs" / "expert_fetch-pick-place_sparse_s0_0123456789ab"  # another experiment's golden run
    other.mkdir(parents=True)
    (other / "summary.json").write_text("{}")
    stale = golden / "runs" / "bc-e2e_fetch-pick-place_sparse_s0_000000000000"  # tiny's, from an older default
    stale.mkdir()
    old = {
        "algorithm": "bc-e2e",
        "env": "fetch-pick-place",
        "reward": "sparse",
        "seed": 0,
        "episodes": 4,
        "steps": None,
        "config": {"lr": 9.0},
    }
    (stale / "spec.json").write_text(json.dumps({"spec": old}))
    assert regress("--golden", str(golden), "--experiments", str(exp), "--regenerate", "--workers", "1").returncode == 0
    assert (other / "summary.json").read_text() == "{}" and not stale.exists()  # only tiny's runs were rebuilt
    shutil.rmtree(other)
    same = regress("--golden", str(golden), "--experiments", str(exp), "--workers", "1")
    assert same.returncode == 0, same.stdout + same.stderr
    # The same plugin with another default learning rate, shadowing the real one on the path.
    changed = tmp_path / "changed"
    shutil.copytree(REPO / "algorithms", changed / "algorithms", ignore=shutil.ignore_patterns("__pycache__"))
    source = changed / "algorithms" / "reactive_bc.py"
    text = source.read_text()
    assert "    lr: float = 1e-4\n" in text
    source.write_text(text.replace("    lr: float = 1e-4\n", "    lr: float = 1e-3\n"))
    moved = regress("--golden", str(golden), "--experiments", str(exp), "--workers", "1", pythonpath=changed)
    assert moved.returncode == 1, moved.stdout + moved.stderr
    assert "changed" in moved.stdout and "spec differs: config.lr" in moved.stdout and "regress: tiny: MOVED" in moved.stderr


def test_regress_judges_a_store_the_smoke_sweeps_already_made_with_fresh(tmp_path):
    """`--fresh STORE` compares without rerunning: the golden store's own copy is unchanged, a copy
    missing one run has moved, and a folder that is no store is one sentence and exit 2."""
    golden = tmp_path / "golden"
    shutil.copytree(REPO / "results" / "golden", golden)
    fresh = tmp_path / "fresh"
    shutil.copytree(golden, fresh)
    same = regress("--golden", str(golden), "--experiments", "fig12", "--fresh", str(fresh))
    assert same.returncode == 0, same.stdout + same.stderr
    assert "regress: fig12: unchanged" in same.stderr
    shutil.rmtree(next((fresh / "runs").glob("ddpg-her_fetch-pick-place_*")))  # one of fig12's (her-lite has ddpg-her runs too)
    moved = regress("--golden", str(golden), "--experiments", "fig12", "--fresh", str(fresh))
    assert moved.returncode == 1 and "regress: fig12: MOVED" in moved.stderr, moved.stdout + moved.stderr
    empty = regress("--golden", str(golden), "--experiments", "fig12", "--fresh", str(tmp_path / "nowhere"))
    assert empty.returncode == 2 and "Traceback" not in empty.stderr
    sentence = f"regress: error: --fresh {tmp_path / 'nowhere'} holds no runs/ folder: it is not a results store"
    assert empty.stderr.strip().splitlines() == [sentence]


def test_exact_runs_from_another_cpu_are_judged_with_the_other_cpu_tolerance(stores, tmp_path):
    """random s2 differs by 0.02: `changed` on one CPU, `within tolerance` (0.05) when made on another."""
    base, _ = stores
    cand = fig11_store(tmp_path / "cand", CANDIDATE)
    for spec_file in (cand / "runs").glob("random_*/spec.json"):
        doc = json.loads(spec_file.read_text())
        doc["provenance"]["cpu"] = "Some Other CPU (AVX2)"
        spec_file.write_text(json.dumps(doc))
    cli("compare", str(base), str(cand), str(SYNTHETIC_FIG11), "--out", str(tmp_path))
    rows = {(r["algorithm"], r["seed"], r["metric"]): r for r in rows_of(tmp_path / "synthetic-fig11.csv") if r["algorithm"] == "random"}
    moved = rows[("random", "2", "progress_mean")]
    assert moved["verdict"] == "within tolerance" and moved["tolerance"] == "0.05" and moved["bit_identical"] == ""
    assert "another CPU" in moved["note"] and ("random", "2", "all figures and metrics.csv") not in rows
    assert rows[("random", "0", "progress_mean")]["verdict"] == "same"


def test_compare_writes_into_neither_store_without_out(stores):
    base, cand = stores
    before = (tree_digest(base), tree_digest(cand))
    done = cli("compare", str(base), str(cand), str(SYNTHETIC_FIG11))
    assert done.returncode == 1 and "no tables written (--out DIR writes them)" in done.stdout
    assert (tree_digest(base), tree_digest(cand)) == before


FIRST = """name = "first-check"
seeds = 3
[[grid]]
algorithms = ["random"]
env = "cartpole"
rewards = ["dense"]
[[grid]]
algorithms = ["random"]
env = "mountain-car"
rewards = ["sparse"]
[profiles.quick]
episodes = 20
eval_every = 10
[profiles.small]
seeds = 2
cells = ["random/cartpole"]
episodes = 20
eval_every = 10
"""


@pytest.mark.slow  # real sweeps through the CLI, about a minute: the slow session (CI) runs it
def test_compare_with_says_bit_identical_or_how_far_on_another_cpu(tmp_path):
    """`reproduce --compare-with`: the sweep's runs against a reference store's, as the README's first command ends."""
    exp = tmp_path / "first.toml"
    exp.write_text(FIRST)
    ref, mine = tmp_path / "ref", tmp_path / "mine"
    assert cli("reproduce", str(exp), "--results", str(ref), "--no-report").returncode == 0
    # A profile of part of the grid (two seeds of one cell) finds the same specs in the reference.
    done = cli("reproduce", str(exp), "--profile", "small", "--results", str(mine), "--compare-with", str(ref))
    assert done.returncode == 0, done.stderr
    assert "2 ran" in done.stdout
    tail = done.stdout.splitlines()[-3:]
    assert tail[0].startswith(f"against {ref} (same CPU kind: ")
    assert tail[1] == "  random/cartpole/dense: 2 runs, all bit-identical"
    assert tail[2].startswith("agrees: bit-identical on the same CPU kind")
    # The reference made on another CPU: judged within tolerances, and by the cell's mean.
    for spec_file in (ref / "runs").glob("random_cartpole*/spec.json"):
        doc = json.loads(spec_file.read_text())
        doc["provenance"]["cpu"] = "Some Other CPU (AVX512)"
        spec_file.write_text(json.dumps(doc))
    other = cli("reproduce", str(exp), "--profile", "small", "--results", str(mine), "--compare-with", str(ref), "--no-report")
    assert other.returncode == 0, other.stdout + other.stderr
    lines = other.stdout.splitlines()[-3:]
    assert "another CPU kind" in lines[0] and "Some Other CPU (AVX512)" in lines[0]
    assert lines[1].startswith("  random/cartpole/dense: 2 runs, return_mean: 2 same")
    assert "mean here" in lines[1] and "(n=2), there" in lines[1] and "(n=3)" in lines[1] and "holds 0" in lines[1]
    # A changed run on the same CPU: the comparison says so and the command fails.
    here = json.loads(next((mine / "runs").glob("*/spec.json")).read_text())["provenance"]["cpu"]
    for spec_file in (ref / "runs").glob("random_cartpole*/spec.json"):
        doc = json.loads(spec_file.read_text())
        doc["provenance"]["cpu"] = here
        spec_file.write_text(json.dumps(doc))
    # A reference run whose metrics differ (checksums made good): on the same CPU that is a change.
    from harness.store import file_sha256, summary_sha256

    ref_run = next((ref / "runs").glob("random_cartpole_dense_s0_*"))
    rows = (ref_run / "metrics.csv").read_text().splitlines()
    rows[1] = rows[1].replace(rows[1].split(",")[1], str(int(rows[1].split(",")[1]) + 1), 1)
    (ref_run / "metrics.csv").write_text("\n".join(rows) + "\n")
    doc = json.loads((ref_run / "summary.json").read_text())
    doc["metrics_sha256"] = file_sha256(ref_run / "metrics.csv")
    doc.pop("summary_sha256")
    doc["summary_sha256"] = summary_sha256(doc)
    (ref_run / "summary.json").write_text(json.dumps(doc))
    changed = cli("reproduce", str(exp), "--profile", "small", "--results", str(mine), "--compare-with", str(ref), "--no-report")
    assert changed.returncode == 1, changed.stdout + changed.stderr
    assert changed.stdout.splitlines()[-1].startswith("DIFFERS")
    assert "random/cartpole/dense: 2 runs, return_mean: 2 same (1 bit-identical)" in changed.stdout
    same = cli("reproduce", str(exp), "--results", str(mine), "--compare-with", str(mine))
    assert same.returncode == 2 and "names the store the sweep writes to" in same.stderr


# ---------------------------------------------------------------- a damaged store never passes the guard (issue 40, defect 1)


def _real_recording(path: Path) -> bytes:
    import rerun as rr

    stream = rr.RecordingStream("rrlbench-test", recording_id="cut")
    stream.save(path)
    for i in range(20):
        stream.set_time("episode", sequence=i)
        stream.log("metrics/success_rate", rr.Scalars(i / 20))
    stream.flush()
    stream.disconnect()
    return path.read_bytes()


def _summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


DAMAGES = {
    "summary-edited": lambda f: (f / "summary.json").write_text(json.dumps({**_summary(f), "success_rate": 0.5})),
    "summary-deleted": lambda f: (f / "summary.json").unlink(),
    "metrics-garbage": lambda f: (f / "metrics.csv").write_text("garbage\x00,\n;;\n"),
    "recording-truncated": lambda f: (f / "recording.rrd").write_bytes(_real_recording(f / "recording.rrd")[:-100]),
    "spec-deleted": lambda f: (f / "spec.json").unlink(),
}
REASONS = {
    "summary-edited": "summary.json does not match its own checksum",
    "summary-deleted": "candidate unfinished",
    "metrics-garbage": "metrics.csv",
    "recording-truncated": "recording.rrd is truncated",
    "spec-deleted": "spec.json is missing",
}


@pytest.fixture(scope="module")
def golden_copy(tmp_path_factory):
    root = tmp_path_factory.mktemp("golden")
    shutil.copytree(REPO / "results" / "golden" / "runs", root / "golden" / "runs")
    return root / "golden"


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_damaged_candidate_fails_compare_strict_and_regress_with_the_reason(golden_copy, tmp_path, damage, capsys):
    """Each used to give "nothing moved beyond tolerance" and exit 0 (`not comparable` counted nowhere)."""
    from harness import cli
    from harness import regress as regress_mod

    cand = tmp_path / "cand"
    shutil.copytree(golden_copy, cand)
    fig12 = rows_of(REPO / "results" / "golden" / "tables" / "fig12" / "runs.csv")
    folder = cand / "runs" / next(r["run_id"] for r in fig12 if r["algorithm"] == "bc-e2e")  # a fig12 smoke run
    DAMAGES[damage](folder)
    assert cli.main(["compare", str(golden_copy), str(cand), "--strict", "--out", str(tmp_path / "t")]) == 1
    out = capsys.readouterr().out
    assert "MOVED" in out.splitlines()[-1]
    rows = [r for r in rows_of(tmp_path / "t" / "all.csv") if r["verdict"] not in ("same", "within tolerance")]
    assert len({(r["algorithm"], r["seed"]) for r in rows}) == 1 and rows[0]["algorithm"] == "bc-e2e", rows
    assert rows[0]["verdict"] == ("not comparable" if damage == "summary-deleted" else "damaged") and REASONS[damage] in rows[0]["note"]
    assert cli.main(["compare", str(golden_copy), str(cand), "--out", str(tmp_path / "t")]) == 0  # not strict: one-sided, as before
    code = regress_mod.main(["--golden", str(golden_copy), "--experiments", "fig12", "--fresh", str(cand)])
    captured = capsys.readouterr()
    assert code == 1 and "regress: fig12: MOVED" in captured.err and "damaged or not finished" in captured.err
    assert REASONS[damage] in captured.out


def test_the_golden_store_against_itself_passes_strict(golden_copy, capsys):
    from harness import cli

    assert cli.main(["compare", str(golden_copy), str(golden_copy), "--strict"]) == 0
    assert "nothing moved beyond tolerance" in capsys.readouterr().out
