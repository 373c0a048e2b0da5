"""`rrlbench report` on small synthetic stores with known numbers: tables, intervals, claims, figures."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import pytest
from scipy import stats as sp
from synth import SYNTHETIC_FIG11, fetch_rows, fig11_store, mario_rows, write_run

from conftest import cli, tree_digest
from harness import registry
from harness.claims import BELOW, CLAIM_COLUMNS, Claim, judge, load_claims, parse_claims
from harness.errors import InputError
from harness.figures import LAYOUTS
from harness.report import AGGREGATE_COLUMNS, PAIR_COLUMNS, PER_RUN_FIRST, PER_RUN_LAST
from harness.resolve import resolve
from harness.results import experiment_runs
from harness.spec import load_experiment
from harness.stats import difference_ci, iqm, mean_ci

STAGES = ["approach", "approach", "manipulate", "retract", "retract"]
# success per seed of each fig12 cell (smoke profile); at 3 seeds the Student-t interval is
# mean +- 4.303 sd / sqrt(3), cut to [0, 1]: bc-e2e's [0.55, 0.65], bc-sequential-freeze's [0, 1].
FIG12 = {
    "bc-e2e": [0.58, 0.6, 0.62],
    "ddpg-her": [0.3, 0.4, 0.5],
    "bc-sequential": [0.0, 0.0, 0.0],
    "bc-sequential-freeze": [0.2, 0.5, 0.8],
    "bc-separate": [0.1, 0.2, None],  # seed 2 failed
    "bc-separate-freeze": [1.0, 1.0],  # seed 2 missing
}


def fig12_store(root: Path) -> Path:
    reg = registry.load()
    for template in load_experiment("fig12").runs("smoke", seeds=1):
        for seed, final in enumerate(FIG12[template.algorithm]):
            spec, _ = resolve(template, reg)
            spec = type(spec)(**{**spec.to_dict(), "seed": seed})
            stages = {"bc-e2e": ["e2e"] * 5, "ddpg-her": None}.get(template.algorithm, STAGES)  # ddpg-her: no stages
            rows = fetch_rows([0.0, 0.5, 1.0, 0.3, final or 0.0], stages=stages)
            status = "failed" if final is None else "complete"
            write_run(root, spec, rows, {"success_rate": final}, status=status)
    return root


def read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_interval_of_known_values_and_the_same_every_time():
    est = mean_ci([0.2, 0.5, 0.8])
    low, high = sp.t.interval(0.95, 2, loc=0.5, scale=sp.sem([0.2, 0.5, 0.8]))
    assert (est.mean, est.low, est.high, est.n, est.method) == pytest.approx((0.5, low, high, 3, "t"), abs=1e-12)
    cut = mean_ci([0.2, 0.5, 0.8], bounds=(0.0, 1.0))  # cut to a rate's range
    assert (cut.low, cut.high) == (0.0, 1.0)
    assert mean_ci([0.3, 0.4, 0.9, 0.1]) == mean_ci([0.3, 0.4, 0.9, 0.1])
    one = mean_ci([0.4])
    assert one.mean == 0.4 and math.isnan(one.low) and math.isnan(one.high)
    diff = difference_ci([1.0, 1.0, 1.0], [0.2, 0.5, 0.8])  # Welch: all the spread is b's, 2 degrees of freedom
    assert (diff.mean, diff.low, diff.high) == pytest.approx((0.5, 0.5 - (high - 0.5), 0.5 + (high - 0.5)), abs=1e-12)
    assert (diff.p, diff.p_min) == pytest.approx((0.05, 0.05))
    assert iqm([1, 2, 3, 4, 100]) == 3.0


def test_fig12_tables_exact_with_failed_and_missing_runs(tmp_path):
    root = fig12_store(tmp_path / "res")
    done = cli("report", "fig12", "--results", str(root))
    assert done.returncode == 0, done.stderr
    tables = root / "tables" / "fig12"
    agg = {(r["algorithm"], r["metric"]): r for r in read(tables / "aggregate.csv")}
    assert list(read(tables / "aggregate.csv")[0]) == list(AGGREGATE_COLUMNS)
    row = agg[("bc-sequential-freeze", "success_rate")]
    assert (row["n_seeds"], row["mean"], row["ci_low"], row["ci_high"], row["method"], row["iqm"], row["values"]) == (
        "3",
        "0.5",
        "0",  # -0.245, cut to the rate's range
        "1",
        "t+cp",  # no narrower than the pooled episodes allow (2 a seed in the smoke profile)
        "0.5",
        "0.2 0.5 0.8",
    )
    e2e = agg[("bc-e2e", "success_rate")]
    floor = sp.binomtest(4, 6).proportion_ci(method="exact")  # 0.58, 0.6, 0.62 of 2 episodes each: 4 of 6
    assert (float(e2e["ci_low"]), float(e2e["ci_high"])) == pytest.approx((floor.low, floor.high), rel=1e-9)  # full precision
    assert e2e["iqm_method"] == "trimmed-t+cp" and len(e2e["ci_low"]) > 8
    assert e2e["episodes"] == "6" and e2e["robust_method"] == "dkw" and e2e["split"] == ""
    assert (root / "tables" / "fig12" / "aggregate.md").read_text().count(f"| {floor.low:.4g} |") >= 1  # printed rounded
    pairs = {(r["a"], r["b"]): r for r in read(tables / "pairs.csv")}
    pair = pairs[("bc-e2e (sparse)", "bc-sequential (sparse)")]  # 0.58, 0.6, 0.62 against 0, 0, 0
    assert (pair["difference"], pair["diff_method"], pair["p_value"], pair["p_min"], pair["poi"]) == (
        "0.6",
        "welch+cp",
        "0.05",
        "0.05",
        "1",
    )
    assert pair["poi_low"] == ""  # 3 runs a side: no bootstrap interval
    sep = agg[("bc-separate", "success_rate")]
    assert (sep["n_seeds"], sep["mean"], sep["n_failed"], sep["n_missing"]) == ("2", repr((0.1 + 0.2) / 2), "1", "0")  # full precision
    assert "s2 failed (RuntimeError: boom)" in sep["not_complete"]
    frz = agg[("bc-separate-freeze", "success_rate")]
    assert (frz["n_seeds"], frz["n_missing"], float(frz["ci_low"]), frz["ci_high"]) == (
        "2",
        "1",
        pytest.approx(0.025**0.25),
        "1",
    )  # 4 of 4 episodes
    assert "s2 missing" in frz["not_complete"]
    runs = read(tables / "per_run.csv")
    assert len(runs) == 18 and list(runs[0])[: len(PER_RUN_FIRST)] == list(PER_RUN_FIRST)
    status = {(r["algorithm"], r["seed"]): r["status"] for r in runs}
    assert status[("bc-separate", "2")] == "failed" and status[("bc-separate-freeze", "2")] == "missing"
    text = (root / "REPORT.md").read_text()
    assert "| bc-separate-freeze_fetch-pick-place_sparse_s2_" in text and "missing" in text
    assert "`" + "0" * 40 + "`" in text and "profile `smoke`" in text and "8 episodes" in text
    assert "![fig12](figures/fig12/fig12.png)" in text
    png = root / "figures" / "fig12" / "fig12.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    svg = png.with_suffix(".svg")  # the same figure as SVG, rebuilt byte for byte (no date, fixed ids)
    assert svg.read_text().lstrip().startswith("<?xml") and "<svg" in svg.read_text()
    svg_before = svg.read_bytes()
    # Every thesis claim is judged; at 8 episodes against the thesis's budgets most cannot be decided.
    claims = {r["claim"]: r for r in read(tables / "claims.csv")}
    assert claims["fig12-e2e-60"]["verdict"] == "inconclusive at this budget"
    assert "| Fig. 12 iii |" in text and "| report | figure | reproduced |" in text  # the verdict summary, per figure
    assert "bc-e2e ran 8 episodes, the claim is about 20000 episodes" in claims["fig12-e2e-60"]["why"]
    # e2e read both ways: each restated claim judged beside its original, and which reading the numbers support
    assert "ddpg-her ran 8 episodes, the claim is about 20000 episodes" in claims["fig12-e2e-60-ddpg-her"]["why"]
    assert "read as `bc-e2e`: " in text and "(fig12-e2e-60, fig12-separate-freeze-beats-e2e, fig12-separate-beats-e2e)" in text
    assert "read as `ddpg-her`: " in text and "the numbers support neither reading yet" in text
    # ddpg-her beside the published one-process curve: three claims of one source, the source named once
    one_worker = [f"fig12-ddpg-her-one-worker-{b}" for b in (5000, 10000, 20000)]
    assert all(claims[c]["verdict"] == "inconclusive at this budget" for c in one_worker)
    assert f"Not from the thesis text: {', '.join(one_worker)}: the one-process openai/baselines runs" in text
    assert text.count("logged in kaixindelele/RHER") == 1
    # A report is rebuilt the same: byte-identical tables, the runs untouched.
    runs_before = tree_digest(root / "runs")
    before = tree_digest(root / "tables")
    again = cli("report", "fig12", "--results", str(root))
    assert again.returncode == 0 and tree_digest(root / "tables") == before and tree_digest(root / "runs") == runs_before
    assert svg.read_bytes() == svg_before


CLAIMS = """
[[claims]]
id = "{id}"
experiment = "fig12"
section = "4.1"
figure = "Fig. 12"
text = "test"
algorithm = "{algorithm}"
reward = "sparse"
metric = "success_rate"
plotted = "test"
budget = {{ episodes = {budget} }}
rule = "{rule}"
thesis = 0.6
{extra}
"""


def claim(id: str, algorithm: str, rule: str, extra: str, budget: int = 8) -> Claim:
    (c,) = parse_claims(CLAIMS.format(id=id, algorithm=algorithm, rule=rule, extra=extra, budget=budget), "test")
    return c


@pytest.mark.parametrize(
    ("c", "verdict"),
    [
        (claim("value-in", "bc-e2e", "value", "tolerance = 0.15"), "reproduced"),  # [0.55, 0.65] inside [0.45, 0.75]
        (claim("value-out", "bc-sequential", "value", "tolerance = 0.15"), BELOW),  # [0, 0]
        (claim("value-edge", "bc-sequential-freeze", "value", "tolerance = 0.15"), "underpowered"),  # [0, 1]
        (claim("least", "bc-e2e", "at_least", "threshold = 0.5"), "reproduced"),
        (claim("least-no", "bc-sequential", "at_least", "threshold = 0.5"), BELOW),
        (claim("most", "bc-sequential", "at_most", "threshold = 0.1"), "reproduced"),
        (claim("most-no", "bc-e2e", "at_most", "threshold = 0.1"), "contradicted (ours above)"),
        # 3 against 3 seeds: the Welch interval clears the line, but the exact test's p cannot go below 0.05 > 0.025
        (claim("gt", "bc-e2e", "greater", 'than = { algorithm = "bc-sequential", reward = "sparse" }\nmargin = 0.4'), "underpowered"),
        (claim("gt-no", "bc-sequential", "greater", 'than = { algorithm = "bc-e2e", reward = "sparse" }'), "underpowered"),
        (claim("gt-?", "bc-sequential-freeze", "greater", 'than = { algorithm = "bc-e2e", reward = "sparse" }'), "underpowered"),
        (claim("ng", "bc-sequential", "not_greater", 'than = { algorithm = "bc-e2e", reward = "sparse" }'), "underpowered"),
        (claim("ng-no", "bc-e2e", "not_greater", 'than = { algorithm = "bc-sequential", reward = "sparse" }'), "underpowered"),
        (claim("budget", "bc-e2e", "value", "tolerance = 0.15", budget=20000), "inconclusive at this budget"),
        (claim("early", "bc-e2e", "at_least", "threshold = 0.5\nearly = true", budget=20000), "reproduced"),
        (claim("early-no", "bc-sequential", "at_least", "threshold = 0.5\nearly = true", budget=20000), "inconclusive at this budget"),
        (claim("one-seed", "bc-separate", "value", "tolerance = 0.15\nmin_seeds = 3"), "underpowered"),  # 2 of 3 complete
        (claim("no-runs", "bc-e2e", "greater", 'than = { algorithm = "bc-e2e:x", reward = "sparse" }'), "not run"),
    ],
    ids=lambda x: x.id if isinstance(x, Claim) else x,
)
def test_claim_judged_each_way(tmp_path_factory, c, verdict):
    """Each rule on the intervals over seeds alone: the smoke runs' 2 evaluation episodes a seed are
    left out here (with them every interval is as wide as 6 episodes allow, test_smoke_episodes_floor)."""
    root = tmp_path_factory.getbasetemp() / "claims-store"
    if not root.exists():
        fig12_store(root)
    er = experiment_runs(root, load_experiment("fig12"))
    assert er.profile == "smoke" and er.matched_by == "run id"
    runs = [dataclasses.replace(r, spec={k: v for k, v in r.spec.items() if k != "eval_episodes"}) for r in er.runs]
    assert judge(c, dataclasses.replace(er, runs=runs)).verdict == verdict


def test_smoke_episodes_floor(tmp_path):
    """With the smoke runs' 2 evaluation episodes a seed, bc-e2e's 0.58, 0.6, 0.62 are 7 of 12
    successes at most: the interval holds Clopper-Pearson's of the pooled episodes, not [0.55, 0.65]."""
    er = experiment_runs(fig12_store(tmp_path / "res"), load_experiment("fig12"))
    v = judge(claim("least", "bc-e2e", "at_least", "threshold = 0.5"), er)
    assert v.verdict == "underpowered" and v.ours.method == "t+cp"
    assert (v.ours.low, v.ours.high) == pytest.approx(sp.binomtest(4, 6).proportion_ci(method="exact")[:2])


def test_claims_file_is_validated():
    assert {c.experiment for c in load_claims()} == {"fig11", "fig12", "cortex", "fig11-lite", "e2e-ablation"}
    for c in load_claims():  # every claim judges cells its experiment has (a variant by its label)
        cells = {(label, reward) for label, _, reward in load_experiment(c.experiment).cells()}
        assert (c.algorithm, c.reward) in cells and (c.than is None or c.than in cells), c.id
    assert all(c.source.startswith("public code") for c in load_claims() if c.experiment == "cortex")
    with pytest.raises(InputError, match="unknown key 'treshold'"):
        parse_claims(CLAIMS.format(id="x", algorithm="a", rule="at_least", extra="treshold = 1", budget=1), "t")
    with pytest.raises(InputError, match="rule 'bigger'"):
        parse_claims(CLAIMS.format(id="x", algorithm="a", rule="bigger", extra="", budget=1), "t")
    with pytest.raises(InputError, match="need 'than'"):
        parse_claims(CLAIMS.format(id="x", algorithm="a", rule="greater", extra="", budget=1), "t")


def test_fig11_report_against_random(tmp_path):
    root = fig11_store(tmp_path / "res")
    done = cli("report", str(SYNTHETIC_FIG11), "--results", str(root))
    assert done.returncode == 0, done.stderr
    claims = {r["claim"]: r for r in read(root / "tables" / "synthetic-fig11" / "claims.csv")}
    # 3 seeds a cell: every Welch interval clears its line, but no exact test at 3 against 3 can go
    # below 0.05, above the verdicts' one-sided 0.025: underpowered, with 4 seeds a side needed
    expected = dict.fromkeys(
        (
            "fig11-a3c-dense-learns", "fig11-a3c-degrades", "fig11-a3c-sparse-fails", "fig11-icm-dense-learns",
            "fig11-icm-sparse-learns", "fig11-icm-beats-a3c-sparse", "fig11-curiosity-beats-random",
        ),
        "underpowered",
    )  # fmt: skip
    expected["fig11-curiosity-30"] = "reproduced"  # best progress [0.55, 0.65]: at least 0.3 less its 0.1, above the thesis's 0.3
    assert {k: v["verdict"] for k, v in claims.items()} == expected
    assert all(claims[k]["seeds_needed"] == "4" for k in expected if k != "fig11-curiosity-30")
    assert float(claims["fig11-a3c-sparse-fails"]["ci_high"]) < 0.05 and claims["fig11-a3c-sparse-fails"]["p_min"] == "0.05"
    assert "ours exceeds the thesis's 0.3" in claims["fig11-curiosity-30"]["why"]
    agg = {(r["algorithm"], r["reward"], r["metric"]): r for r in read(root / "tables" / "synthetic-fig11" / "aggregate.csv")}
    assert agg[("random", "none", "progress_mean")]["mean"] == "0.21"
    assert agg[("a3c", "dense", "progress_mean")]["budget_unit"] == "steps"
    text = (root / "REPORT.md").read_text()
    assert "matched to the experiment by run id" in text and "10000000 steps" in text
    assert (root / "figures" / "synthetic-fig11" / "synthetic-fig11.png").is_file()


def test_report_md_keeps_every_experiment(tmp_path):
    root = fig11_store(tmp_path / "res")
    fig12_store(root)
    assert cli("report", str(SYNTHETIC_FIG11), "--results", str(root)).returncode == 0
    assert cli("report", "fig12", "--results", str(root)).returncode == 0
    text = (root / "REPORT.md").read_text()
    assert "## synthetic-fig11" in text and "## fig12" in text


@pytest.mark.parametrize("what", ["no runs folder", "empty", "other experiment"])
def test_nothing_to_report_is_one_sentence(tmp_path, what):
    root = tmp_path / "res"
    if what != "no runs folder":
        (root / "runs").mkdir(parents=True)
    if what == "other experiment":
        fig11_store(root)
    before = tree_digest(root)
    done = cli("report", "fig12", "--results", str(root))
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr
    assert {"no runs folder": "is not a results folder", "empty": "holds no runs", "other experiment": "no runs of experiment fig12"}[
        what
    ] in done.stderr
    assert tree_digest(root) == before


def test_docs_document_the_table_columns():
    readme = (Path(__file__).parent.parent / "docs" / "reports.md").read_text()
    for name, columns in (
        ("aggregate.csv", AGGREGATE_COLUMNS),
        ("claims.csv", CLAIM_COLUMNS),
        ("per_run.csv", PER_RUN_FIRST + ("...",) + PER_RUN_LAST),
        ("pairs.csv", PAIR_COLUMNS),
    ):
        assert f"`{name}`: `{', '.join(columns)}`" in readme


# success per seed of each cortex cell (smoke profile: 4 episodes, far below the claims' 9000)
CORTEX = {
    ("temporal-cortex", "dense"): [0.97, 0.98, 0.99],
    ("temporal-cortex", "sparse"): [0.5, 0.6, 0.7],
    ("bc-e2e", "sparse"): [0.0, 0.05, 0.1],
}


def test_cortex_report_judges_the_public_code_claims_and_draws_both_rewards(tmp_path):
    root = tmp_path / "res"
    reg = registry.load()
    for template in load_experiment("cortex").runs("smoke", seeds=1):
        for seed, final in enumerate(CORTEX[(template.algorithm, template.reward)]):
            spec, _ = resolve(template, reg)
            write_run(root, type(spec)(**{**spec.to_dict(), "seed": seed}), fetch_rows([0.0, final / 2, final]), {"success_rate": final})
    done = cli("report", "cortex", "--results", str(root))
    assert done.returncode == 0, done.stderr
    claims = {r["claim"]: r for r in read(root / "tables" / "cortex" / "claims.csv")}
    assert {k: v["verdict"] for k, v in claims.items()} == {
        # t [0.955, 1] >= 0.88, but from 3 seeds' few smoke episodes the floor holds 0.88: not reproduced early
        "cortex-dense-98": "inconclusive at this budget",
        "cortex-sparse-90": "inconclusive at this budget",  # t [0.35, 0.85] holds 0.8 after 4 of 9000 episodes
        "cortex-e2e-25": "inconclusive at this budget",  # e2e's 4 smoke episodes, not the claim's 20000
    }
    agg = {(r["algorithm"], r["reward"], r["metric"]): r for r in read(root / "tables" / "cortex" / "aggregate.csv")}
    assert agg[("temporal-cortex", "sparse", "success_rate")]["mean"] == "0.6"
    text = (root / "REPORT.md").read_text()
    assert "## cortex" in text and "Not from the thesis text: cortex-dense-98: public code cvas-ug/simple-reactive-nn" in text
    layout = LAYOUTS["cortex"]
    assert layout.panels == "reward" and layout.reference == ("bc-e2e", "sparse")
    assert (root / "figures" / "cortex" / "cortex.png").is_file()


def test_profiles_naming_the_same_specs_resolve_to_the_default_profile():
    """references' quick and thesis profiles give the same run ids: the committed store's runs are
    reported under the default profile, as `reproduce references` writes them, not the other one."""
    exp = load_experiment("references")
    assert exp.default_profile == "quick"
    assert experiment_runs(Path(__file__).parents[1] / "results", exp).profile == "quick"


def test_an_ablation_report_gives_each_variant_against_the_baseline_largest_first(tmp_path):
    """e2e-ablation's section says, from the runs, how far each variant's final success is from the
    baseline variant's (Welch interval, permutation p), largest first."""
    from harness.report import report_experiment

    exp = load_experiment("e2e-ablation")
    values = {"default": [0.0, 0.02], "phase-input": [0.5, 0.7], "replay": [0.01, 0.05]}
    for template in exp.runs("smoke", seeds=2):
        spec, _ = resolve(template, registry.load())
        v = values.get(template.variant, [0.0, 0.0])[spec.seed]
        write_run(tmp_path, spec, fetch_rows([0.0, v]), {"success_rate": v})
    report_experiment(tmp_path, exp, "smoke")
    text = (tmp_path / "REPORT.md").read_text()
    line = next(x for x in text.splitlines() if x.startswith("Against the baseline `bc-e2e:default`"))
    assert line.index("`bc-e2e:phase-input` +0.59 [") < line.index("`bc-e2e:replay` +0.02 [") < line.index("`bc-e2e:normalise` -0.01")
    assert "(p = 0.17, n = 2)" in line  # 2 against 2 seeds: the smallest permutation p is 1/6


def test_a_profile_with_a_report_of_its_own_is_reported_beside_the_experiments_section(tmp_path):
    # fig11's `long` profile reports as fig11-long: its runs never join (or displace) the quick section.
    root, reg, exp = tmp_path / "res", registry.load(), load_experiment("fig11")
    assert exp.report_name("long") == "fig11-long" and exp.report_name("quick") == "fig11"
    for profile, final in (("quick", 0.3), ("long", 0.6)):
        for template in exp.runs(profile):
            spec = resolve(template, reg)[0]
            budget = spec.budget[1]
            write_run(root, spec, mario_rows([0.1, final], every=budget), {"progress_mean": final, "progress_max": final + 0.1})
    done = cli("report", "fig11", "--results", str(root))
    assert done.returncode == 0, done.stderr
    quick = read(root / "tables" / "fig11" / "per_run.csv")
    long = read(root / "tables" / "fig11-long" / "per_run.csv")
    assert len(quick) == 18 and {r["progress_mean"] for r in quick} == {"0.3"}
    assert len(long) == 18 and {r["progress_mean"] for r in long} == {"0.6"}
    text = (root / "REPORT.md").read_text()
    assert "## fig11\n" in text and "## fig11-long\n" in text and "profile `long`" in text
    assert (root / "figures" / "fig11-long" / "fig11.png").is_file()
    assert experiment_runs(root, exp).profile == "quick"  # the profile with most runs, of those reported in fig11's section


def test_an_experiment_whose_every_profile_reports_apart_prints_each_section_once(tmp_path):
    # With no profile left for the experiment's own section, `report` writes and prints each profile's once.
    toml = tmp_path / "apart.toml"
    toml.write_text(
        'name = "apart"\nclaims = "fig11"\ndescription = "fig11 long alone"\nseeds = 1\ndefault_profile = "long"\n'
        '[[grid]]\nalgorithms = ["a3c"]\nenv = "mario-1-1"\nrewards = ["dense"]\n'
        '[[grid]]\nalgorithms = ["random"]\nenv = "mario-1-1"\nrewards = ["none"]\n'
        '[profiles.long]\nreport = "apart-long"\nsteps = 250000\neval_every = 25000\n'
        "[profiles.long.algorithms]\nrandom = { episodes = 55, eval_every = 5 }\n"
    )
    root, reg, exp = tmp_path / "res", registry.load(), load_experiment(str(toml))
    for template in exp.runs("long"):
        spec = resolve(template, reg)[0]
        write_run(root, spec, mario_rows([0.1, 0.3], every=spec.budget[1]), {"progress_mean": 0.3, "progress_max": 0.4})
    done = cli("report", str(toml), "--results", str(root))
    assert done.returncode == 0, done.stderr
    assert [x for x in done.stdout.splitlines() if x in ("apart:", "apart-long:")] == ["apart-long:"]
    assert (root / "REPORT.md").read_text().count("## apart-long\n") == 1


def test_a_user_experiment_file_outside_the_repository_with_claims_of_its_own_is_judged(tmp_path):
    """A user's experiment (their own paper's claims, one inline and one in a claims file beside it)
    gets the same verdicts as the thesis's, without editing the package."""
    from test_claims import MORE, OWN

    user = tmp_path / "elsewhere"
    user.mkdir()
    (user / "my.toml").write_text(OWN)
    (user / "more-claims.toml").write_text(MORE)
    exp, reg, root = load_experiment(str(user / "my.toml")), registry.load(), tmp_path / "res"
    values = {"bc-separate": [0.95, 0.96, 0.97, 0.98], "bc-e2e": [0.0, 0.01, 0.02, 0.0]}
    for template in exp.runs("quick", seeds=4):
        spec = resolve(template, reg)[0]
        v = values[spec.algorithm][spec.seed]
        stages = ["e2e"] * 2 if spec.algorithm == "bc-e2e" else STAGES[:2]
        write_run(root, spec, fetch_rows([0.0, v], stages=stages), {"success_rate": v, "retract_success": v})
    done = cli("report", str(user / "my.toml"), "--profile", "quick", "--results", str(root))
    assert done.returncode == 0, done.stderr
    claims = {r["claim"]: r for r in read(root / "tables" / "my-fig12" / "claims.csv")}
    assert claims["mine-separate-90"]["verdict"] == "reproduced" and claims["mine-beats-e2e"]["verdict"] == "reproduced"
    assert claims["mine-beats-e2e"]["p_value"] == repr(1 / 70) and claims["mine-beats-e2e"]["method"] == "welch+cp"
    assert "my paper, Fig. 2" in (root / "REPORT.md").read_text()
    (user / "more-claims.toml").write_text(MORE.replace('"bc-e2e"', '"bc-sequential"'))
    bad = cli("report", str(user / "my.toml"), "--profile", "quick", "--results", str(root))
    assert bad.returncode == 2 and "no cell of experiment my-fig12" in bad.stderr and bad.stderr.count("\n") == 1
