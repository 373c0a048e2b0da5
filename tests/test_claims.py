"""harness.claims on hand-made runs: the thesis's measure and the second one beside it, a compared
cell's own measure, the permutation p at the verdict's own level, `low n`, budgets held in the
claim's unit only, every verdict of the vocabulary (with its direction), the seeds needed, the
floor from the evaluation episodes, and an experiment file's own claims."""

from __future__ import annotations

import dataclasses
import math

import pytest

from harness.claims import BELOW, VERDICTS, Claim, experiment_claims, judge, load_claims, parse_claims, profile_claims, readings
from harness.errors import InputError
from harness.results import ExperimentRuns, Run
from harness.spec import load_experiment
from harness.stats import ALPHA


def run(
    algorithm: str, reward: str, seed: int, summary: dict, budget: tuple[str, int] = ("episodes", 7500), eval_episodes: int | None = None
) -> Run:
    spec = {"algorithm": algorithm, "env": "fetch-pick-place", "reward": reward, "seed": seed, budget[0]: budget[1]}
    spec |= {"eval_episodes": eval_episodes} if eval_episodes else {}
    return Run(f"{algorithm}_{reward}_s{seed}", spec, "complete", summary)


def store(runs: list[Run]) -> ExperimentRuns:
    cells = list(dict.fromkeys(r.cell for r in runs))
    return ExperimentRuns(load_experiment("fig12"), "thesis", runs, "run id", cells)


def claim(extra: str, metric: str = "retract_success", algorithm: str = "bc-separate", rule: str = "at_least") -> Claim:
    text = f"""
[[claims]]
id = "t"
experiment = "fig12"
section = "4.1"
figure = "Fig. 12"
text = "test"
algorithm = "{algorithm}"
reward = "sparse"
metric = "{metric}"
plotted = "the stage evaluations"
budget = {{ episodes = 7500 }}
rule = "{rule}"
thesis = 0.6
{extra}
"""
    (c,) = parse_claims(text, "test")
    return c


# bc-separate: every stage reaches 100% with the other phases scripted, the combined controller fails
SEPARATE = [run("bc-separate", "sparse", s, {"retract_success": 1.0, "success_rate": v}) for s, v in enumerate([0.0, 0.01, 0.02])]
E2E = [run("bc-e2e", "sparse", s, {"success_rate": v}, ("episodes", 20000)) for s, v in enumerate([0.58, 0.6, 0.62])]


def test_the_verdict_follows_the_plotted_measure_with_the_second_beside():
    v = judge(claim('threshold = 0.6\nalso = "success_rate"'), store(SEPARATE))
    assert (v.verdict, v.ours.mean, v.ours.method, v.ours.n) == ("reproduced", 1.0, "t", 3)
    assert v.also is not None and v.also.verdict == BELOW and v.also.ours.mean == pytest.approx(0.01)
    assert v.caveat == "low n"  # 3 seeds


def test_a_compared_cell_is_judged_on_its_own_measure_with_the_permutation_p_at_the_same_level():
    """The Welch interval clears the margin at 3 against 3 seeds, but the exact test cannot go below
    0.05 there, above the verdict's one-sided 0.025: underpowered, until 4 seeds a side."""
    c = claim('than = { algorithm = "bc-e2e", reward = "sparse", metric = "success_rate" }\nmargin = 0.2', rule="greater")
    v = judge(c, store(SEPARATE + E2E))
    assert v.verdict == "underpowered" and v.ours.mean == pytest.approx(0.4) and v.ours.method == "welch" and v.ours.low > 0.2
    assert (v.ours.p, v.ours.p_min) == (pytest.approx(0.05), pytest.approx(0.05))
    assert "the exact test's smallest p at 3 seeds is 0.05, above 0.025" in v.why
    assert v.poi.mean == 1.0 and v.needed == 4  # every separate run beats every e2e run; 4 a side let the exact test pass
    four = [run("bc-separate", "sparse", s, {"retract_success": 1.0}) for s in range(4)]
    e2e4 = E2E + [run("bc-e2e", "sparse", 3, {"success_rate": 0.61}, ("episodes", 20000))]
    v4 = judge(c, store(four + e2e4))
    assert v4.verdict == "reproduced" and v4.ours.p <= ALPHA and "exact p 0.0143 <= 0.025" in v4.why
    without = judge(claim('than = { algorithm = "bc-e2e", reward = "sparse" }\nmargin = 0.2', rule="greater"), store(SEPARATE + E2E))
    assert without.verdict == "not run" and "has no complete run with retract_success" in without.why  # e2e has no stages


def test_five_seeds_carry_no_low_n():
    five = [run("bc-separate", "sparse", s, {"retract_success": 1.0, "success_rate": 0.0}) for s in range(5)]
    assert judge(claim("threshold = 0.6"), store(five)).caveat == ""


def test_a_reference_budgeted_in_episodes_does_not_make_a_steps_claim_short():
    """fig11-a3c-sparse-fails compares a3c (steps) with random (episodes): only a3c's steps count."""
    (c,) = [c for c in load_claims() if c.id == "fig11-a3c-sparse-fails"]

    def mario(algorithm: str, reward: str, budget: dict) -> list[Run]:
        spec = {"algorithm": algorithm, "env": "mario-1-1", "reward": reward, **budget}
        values = [0.2, 0.21, 0.22, 0.23, 0.24]
        return [Run(f"{algorithm}{s}", spec | {"seed": s}, "complete", {"progress_mean": v}) for s, v in enumerate(values)]

    a3c, rnd = mario("a3c", "sparse", {"steps": 10_000_000}), mario("random", "none", {"episodes": 100})
    er = ExperimentRuns(load_experiment("fig11"), "thesis", a3c + rnd, "run id", [r.cell for r in (a3c[0], rnd[0])])
    v = judge(c, er)
    assert v.verdict == "reproduced", v.why
    short = [Run(r.run_id, {**r.spec, "steps": 8000}, "complete", r.summary) for r in a3c]
    er_short = ExperimentRuns(er.experiment, "quick", short + rnd, "run id", er.cells)
    assert judge(c, er_short).verdict == "inconclusive at this budget"
    assert "a3c ran 8000 steps, the claim" in judge(c, er_short).why and "random ran" not in judge(c, er_short).why


def test_every_shipped_claim_names_what_the_thesis_plotted():
    claims = load_claims()
    assert all(c.plotted for c in claims)
    separate = [c for c in claims if c.algorithm in ("bc-separate", "bc-separate-freeze") and c.metric != "episodes"]
    assert separate and all(c.metric == "retract_success" and c.also == "success_rate" for c in separate)


def test_claim_keys_are_checked():
    with pytest.raises(InputError, match="'also' names its own metric"):
        claim('also = "retract_success"')
    with pytest.raises(InputError, match="'than' takes algorithm, reward"):
        claim('than = { algorithm = "bc-e2e", reward = "sparse", metrc = "x" }', rule="greater")
    assert math.isnan(judge(claim("threshold = 0.6"), store(E2E)).ours.mean)  # no bc-separate runs at all


RESTATED = """
[[claims]]
id = "a"
experiment = "fig12"
section = "4.1"
figure = "Fig. 12"
text = "e2e reaches at least half"
algorithm = "bc-e2e"
reward = "sparse"
metric = "success_rate"
plotted = "the final evaluation"
budget = {{ episodes = 20000 }}
rule = "at_least"
thesis = 0.5
threshold = 0.5

[[claims]]
id = "b"
experiment = "fig12"
section = "4.1"
figure = "Fig. 12"
text = "e2e reaches at least half, e2e read as RL"
algorithm = "{algorithm}"
reward = "sparse"
metric = "success_rate"
plotted = "the final evaluation"
budget = {{ episodes = 20000 }}
rule = "{rule}"
thesis = 0.5
threshold = 0.5
restates = "{restates}"
"""


def test_a_claim_restated_with_another_reading_says_which_reading_the_numbers_support():
    claims = parse_claims(RESTATED.format(algorithm="ddpg-her", rule="at_least", restates="a"), "test")
    rl = [run("ddpg-her", "sparse", s, {"success_rate": v}, ("episodes", 20000)) for s, v in enumerate([0.0, 0.01, 0.02])]
    verdicts = [judge(c, store(E2E + rl)) for c in claims]
    assert [v.verdict for v in verdicts] == ["reproduced", BELOW]
    assert readings(verdicts) == (
        "Claims judged under two readings of one cell: read as `bc-e2e`: 1 reproduced (a); "
        "read as `ddpg-her`: 1 contradicted (ours below) (b). "
        "A reading is supported when every claim read that way is reproduced: the numbers support reading it as `bc-e2e`."
    )
    assert readings(verdicts[:1]) == ""  # nothing restated
    shipped = {c.id: c for c in load_claims()}
    assert {c.restates for c in shipped.values() if c.algorithm == "ddpg-her" or (c.than or ("",))[0] == "ddpg-her"} == {
        "fig12-e2e-60", "fig12-separate-freeze-beats-e2e", "fig12-separate-beats-e2e"
    }  # fmt: skip


@pytest.mark.parametrize(
    "algorithm, rule, restates, message",
    [
        ("ddpg-her", "at_least", "zz", "restates 'zz', which is not a claim there"),
        ("bc-e2e", "at_least", "a", "with exactly one cell"),  # the same cell: no other reading
        ("ddpg-her", "at_most", "a", "with exactly one cell"),  # another rule: another claim
    ],
)
def test_a_restated_claim_must_read_one_cell_otherwise(algorithm, rule, restates, message):
    with pytest.raises(InputError, match=message):
        parse_claims(RESTATED.format(algorithm=algorithm, rule=rule, restates=restates), "test")


def test_a_run_longer_than_the_claim_is_judged_on_its_curve_at_the_budget(tmp_path):
    """bc-e2e at 20000 episodes judged for a 7500-episode claim: the curve at 7500, not the last value."""

    def long_run(seed: int, curve: list[tuple[int, float]], episodes: int = 20000) -> Run:
        folder = tmp_path / f"s{seed}_{episodes}_{len(curve)}"
        folder.mkdir()
        rows = "".join(f"{e},{e * 50},{v}\n" for e, v in curve)
        (folder / "metrics.csv").write_text("episode,env_step,success_rate\n" + rows)
        spec = {"algorithm": "bc-e2e", "env": "fetch-pick-place", "reward": "sparse", "seed": seed, "episodes": episodes}
        return Run(f"e2e{seed}_{episodes}", spec, "complete", {"success_rate": curve[-1][1]}, folder=folder)

    curve = [(0, 0.0), (5000, 0.01), (7400, 0.02), (10000, 0.7), (20000, 0.8)]
    c = claim("threshold = 0.6", metric="success_rate", algorithm="bc-e2e")
    v = judge(c, store([long_run(s, curve) for s in range(3)]))
    assert v.verdict == BELOW and v.ours.mean == pytest.approx(0.02), v.why
    assert "bc-e2e read at 7500 episodes on the curves of its 20000-episodes runs" in v.why
    # a run of the claim's own budget, and one that stopped (its schedule done) before it, give their summaries
    for episodes, stop in ((7500, curve[:3] + [(7500, 0.9)]), (20000, curve[:2] + [(6000, 0.9)])):
        v = judge(c, store([long_run(s, stop, episodes) for s in range(3)]))
        assert v.ours.mean == pytest.approx(0.9) and "read at" not in v.why


# ---------------------------------------------------------------- the verdict vocabulary, one rule each


def fetch(algorithm: str, values: list[float], episodes: int | None = 100, budget: int = 7500) -> list[Run]:
    """Runs of one cell whose success rates (and retract successes) are `values`, each from `episodes` evaluation episodes."""
    return [
        run(algorithm, "sparse", s, {"success_rate": v, "retract_success": v}, ("episodes", budget), episodes) for s, v in enumerate(values)
    ]


GREATER = 'than = { algorithm = "bc-e2e", reward = "sparse" }'


@pytest.mark.parametrize(
    ("rule", "extra", "ours", "theirs", "verdict", "size"),
    [
        ("at_least", "threshold = 0.6", [0.9, 0.92, 0.94], None, "reproduced", 0.32),
        ("at_least", "threshold = 0.6", [0.1, 0.12, 0.14], None, BELOW, -0.48),
        ("at_most", "threshold = 0.6", [0.95, 1.0, 1.0, 0.99, 0.94], None, "contradicted (ours above)", 0.376),  # fig12 i
        ("at_least", "threshold = 0.6", [0.3, 0.6, 0.9], None, "underpowered", 0.0),
        ("value", "tolerance = 0.1", [0.1, 0.12, 0.14], None, BELOW, -0.38),
        ("value", "tolerance = 0.1", [0.95, 0.96, 0.97], None, "contradicted (ours above)", 0.26),
        ("greater", GREATER + "\nequivalence = 0.1", [0.0, 0.06, 0.03], [0.0, 0.06, 0.03], "equivalent", 0.0),  # gripper-scripted
        ("greater", GREATER, [0.0, 0.06, 0.03], [0.0, 0.06, 0.03], "underpowered", 0.0),  # no bound stated: no equivalence
        ("greater", GREATER, [0.0, 0.01, 0.0, 0.02], [0.6, 0.61, 0.62, 0.6], BELOW, -0.6),
        ("greater", GREATER, [0.0, 0.01, 0.0], [0.6, 0.61, 0.62], "underpowered", -0.6066666666666667),  # 3 vs 3: p >= 0.05
        ("not_greater", GREATER + "\nmargin = 0.05", [0.6, 0.61, 0.62, 0.6], [0.0, 0.01, 0.0, 0.02], "contradicted (ours above)", 0.55),
        ("not_greater", GREATER + "\nmargin = 0.05", [0.0, 0.01, 0.0, 0.02], [0.6, 0.61, 0.62, 0.6], "reproduced", -0.65),
    ],
)
def test_each_verdict_has_one_rule_and_says_which_way(rule, extra, ours, theirs, verdict, size):
    c = claim(extra, metric="success_rate", rule=rule)
    runs = fetch("bc-separate", ours) + (fetch("bc-e2e", theirs) if theirs else [])
    v = judge(c, store(runs))
    assert v.verdict == verdict and verdict in VERDICTS, v.why
    assert v.size == pytest.approx(size, abs=1e-9)
    if rule in ("greater", "not_greater"):  # one level: a reproduced / contradicted comparison has its exact p at ALPHA
        assert (v.ours.p <= ALPHA) == (verdict == "reproduced") or verdict != "reproduced"
        assert verdict not in ("reproduced", BELOW, "contradicted (ours above)") or min(v.ours.p, v.p_against) <= ALPHA
        assert v.ours.low <= v.ours.high and v.values[1] == tuple(theirs)


def test_the_p_shown_is_the_claim_s_own_direction():
    """not_greater claims ours at or below the margin: its p tests that side (small when reproduced),
    p_against the other; a greater claim's p tests ours above."""
    ng = claim(GREATER + "\nmargin = 0.05", metric="success_rate", rule="not_greater")
    v = judge(ng, store(fetch("bc-separate", [0.0, 0.01, 0.0, 0.02]) + fetch("bc-e2e", [0.6, 0.61, 0.62, 0.6])))
    assert v.verdict == "reproduced" and v.ours.p == pytest.approx(1 / 70) and v.p_against == pytest.approx(1.0)
    g = claim(GREATER, metric="success_rate", rule="greater")
    v = judge(g, store(fetch("bc-separate", [0.6, 0.61, 0.62, 0.6]) + fetch("bc-e2e", [0.0, 0.01, 0.0, 0.02])))
    assert v.verdict == "reproduced" and v.ours.p == pytest.approx(1 / 70) and v.p_against == pytest.approx(1.0)


def test_no_flags_in_the_episodes_is_no_zero_width_interval():
    """fig11-lite's MountainCar: 0 flags in 5 x 10 episodes against random's 0 in 5 x 100. The
    interval holds Newcombe's [-0.007, 0.071], so a margin of 0.05 is not cleared: underpowered,
    not reproduced from [0, 0]; and "ICM learns" is underpowered, not contradicted."""
    fails = claim(GREATER + "\nmargin = 0.05", metric="success_rate", rule="not_greater")
    learner, rnd = fetch("bc-separate", [0.0] * 5, episodes=10), fetch("bc-e2e", [0.0] * 5, episodes=100)
    v = judge(fails, store(learner + rnd))
    assert v.verdict == "underpowered" and v.ours.method == "welch+cp" and v.ours.high == pytest.approx(0.0711, abs=1e-4)
    assert v.needed is not None and v.needed > 5  # more seeds' episodes would bring the floor under 0.05
    learns = judge(claim(GREATER, metric="success_rate", rule="greater"), store(learner + rnd))
    assert learns.verdict == "underpowered" and learns.needed is None  # no effect seen to plan for
    alone = judge(claim("threshold = 0.05", metric="success_rate", rule="at_most"), store(learner))
    assert alone.ours.high == pytest.approx(0.0711, abs=1e-4) and alone.verdict == "underpowered"


def test_not_run_and_too_few_seeds():
    c = claim(GREATER, metric="success_rate", rule="greater")
    v = judge(c, store(fetch("bc-separate", [0.5, 0.6])))
    assert v.verdict == "not run" and "no bc-e2e (sparse) runs" in v.why
    missing = [Run(f"m{s}", {"algorithm": "bc-e2e", "env": "fetch-pick-place", "reward": "sparse", "seed": s}, "missing") for s in range(3)]
    v = judge(c, store(fetch("bc-separate", [0.5, 0.6]) + missing))
    assert v.verdict == "not run" and "(3 missing)" in v.why
    few = judge(claim("threshold = 0.5\nmin_seeds = 3", metric="success_rate"), store(fetch("bc-separate", [0.5, 0.6])))
    assert few.verdict == "underpowered" and "needs 3" in few.why


def test_a_reaches_claim_says_when_ours_exceeds_the_thesis():
    c = claim("threshold = 0.45\nearly = true", metric="success_rate", algorithm="bc-separate")  # thesis 0.6
    v = judge(c, store(fetch("bc-separate", [1.0, 1.0, 1.0], budget=5000)))
    assert v.verdict == "reproduced" and v.exceeds and "ours exceeds the thesis's 0.6 (interval low 0.988)" in v.why
    assert v.ours.low == pytest.approx(0.9878, abs=1e-4)  # 300 of 300 episodes: not the point [1, 1]
    shipped = {c.id: c for c in load_claims()}
    for cid in ("fig12-e2e-60", "e2e-ablation-phase-input-replay-60", "fig11-curiosity-30"):
        assert shipped[cid].rule == "at_least" and shipped[cid].early, cid


def test_split_seeds_are_flagged_with_their_values():
    c = claim(GREATER, metric="success_rate", rule="greater")
    v = judge(c, store(fetch("bc-separate", [0.21, 0.33, 0.83]) + fetch("bc-e2e", [0.0, 0.06, 0.03])))
    assert v.caveat == "low n; seeds split: bc-separate 0.21 0.33 0.83"
    assert v.values == ((0.21, 0.33, 0.83), (0.0, 0.06, 0.03))


# ---------------------------------------------------------------- an experiment file's own claims

OWN = """
name = "my-fig12"
claims_file = "more-claims.toml"
description = "a user's paper's two claims: one in the experiment file, one in a claims file beside it"
seeds = 3
[[grid]]
algorithms = ["bc-separate", "bc-e2e"]
env = "fetch-pick-place"
rewards = ["sparse"]
[profiles.quick]
episodes = 7500

[[claims]]
id = "mine-separate-90"
section = "mine"
figure = "my paper, Fig. 1"
text = "separate reaches 90%"
algorithm = "bc-separate"
reward = "sparse"
metric = "success_rate"
plotted = "success rate"
budget = { episodes = 7500 }
rule = "at_least"
thesis = 0.9
threshold = 0.9
"""

MORE = """
[[claims]]
id = "mine-beats-e2e"
section = "mine"
figure = "my paper, Fig. 2"
text = "separate beats e2e"
algorithm = "bc-separate"
reward = "sparse"
metric = "success_rate"
plotted = "success rate"
budget = { episodes = 7500 }
rule = "greater"
than = { algorithm = "bc-e2e", reward = "sparse" }
thesis = "> e2e"
"""


def test_an_experiment_file_outside_the_package_carries_claims_of_its_own(tmp_path):
    (tmp_path / "my.toml").write_text(OWN)
    (tmp_path / "more-claims.toml").write_text(MORE)
    exp = load_experiment(str(tmp_path / "my.toml"))
    claims = experiment_claims(exp)
    assert [c.id for c in claims] == ["mine-separate-90", "mine-beats-e2e"]
    # judged on a built-in's claims as well (`claims = "fig12"`: then no [[claims]] tables, TOML has one `claims`)
    beside = OWN.split("[[claims]]")[0].replace('claims_file = "more-claims.toml"', 'claims = "fig12"\nclaims_file = "more-claims.toml"')
    (tmp_path / "thesis-too.toml").write_text(beside.replace('"my-fig12"', '"my-fig12b"'))
    both = experiment_claims(load_experiment(str(tmp_path / "thesis-too.toml")))
    assert {c.experiment for c in both} == {"fig12", "my-fig12b"} and both[-1].id == "mine-beats-e2e"
    cells = list(dict.fromkeys(r.cell for r in fetch("bc-separate", [0.95] * 4) + fetch("bc-e2e", [0.0] * 4)))
    er = ExperimentRuns(
        exp, "quick", fetch("bc-separate", [0.95, 0.96, 0.97, 0.98]) + fetch("bc-e2e", [0.0, 0.01, 0.02, 0.0]), "run id", cells
    )
    verdicts = {c.id: judge(c, er) for c in claims if c.experiment == "my-fig12"}
    assert verdicts["mine-separate-90"].verdict == "reproduced" and verdicts["mine-beats-e2e"].verdict == "reproduced"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (('rule = "at_least"', 'rule = "most"'), "rule 'most'"),
        (("threshold = 0.9", "treshold = 0.9"), "unknown key 'treshold'"),
        (('algorithm = "bc-separate"\nreward', 'algorithm = "bc-sequential"\nreward'), "no cell of experiment my-fig12"),
        (('section = "mine"', 'experiment = "fig12"\nsection = "mine"'), "its claims judge 'my-fig12'"),
    ],
)
def test_an_experiment_file_s_claims_are_validated_like_the_thesis_s(tmp_path, change, message):
    (tmp_path / "my.toml").write_text(OWN.replace(*change, 1))
    (tmp_path / "more-claims.toml").write_text(MORE)
    with pytest.raises(InputError, match=message):
        experiment_claims(load_experiment(str(tmp_path / "my.toml")))


def test_a_claim_naming_its_env_judges_that_env_s_cells_only():
    """her-lite has ddpg-her and random on two envs, both sparse: each claim's `env` picks its cells."""
    claims = {c.id: c for c in experiment_claims(load_experiment("her-lite"))}

    def on(env: str, algorithm: str, values: list[float], budget: int) -> list[Run]:
        runs = [run(algorithm, "sparse", s, {"success_rate": v}, ("episodes", budget), 50) for s, v in enumerate(values)]
        return [Run(f"{r.run_id}_{env}", {**r.spec, "env": env}, r.status, r.summary) for r in runs]

    runs = on("fetch-reach", "ddpg-her", [1.0, 0.98, 1.0, 0.96, 1.0], 200) + on("fetch-push", "ddpg-her", [0.1, 0.0, 0.2, 0.1, 0.0], 5000)
    runs += on("fetch-reach", "random", [0.04, 0.06, 0.05, 0.05, 0.04], 100) + on(
        "fetch-push", "random", [0.06, 0.07, 0.05, 0.06, 0.08], 100
    )
    er = ExperimentRuns(load_experiment("her-lite"), "quick", runs, "run id", list(dict.fromkeys(r.cell for r in runs)))
    assert judge(claims["her-lite-reach-90"], er).verdict == "reproduced"
    assert judge(claims["her-lite-reach-beats-random"], er).verdict == "reproduced"
    assert judge(claims["her-lite-push-50"], er).verdict.startswith("contradicted (ours below")
    reach_only = ExperimentRuns(er.experiment, "quick", [r for r in runs if r.spec["env"] == "fetch-reach"], "run id", er.cells[:1])
    assert judge(claims["her-lite-push-beats-random"], reach_only).verdict == "not run"


def test_a_profile_reports_the_claims_it_runs_and_those_no_profile_runs():
    """her-lite's quick profile runs FetchReach, push FetchPush: each report judges its own claims only."""
    exp = load_experiment("her-lite")
    claims = experiment_claims(exp)
    ids = lambda profile: [c.id for c in profile_claims(exp, profile, claims)]  # noqa: E731
    assert ids("quick") == ["her-lite-reach-90", "her-lite-reach-beats-random"]
    assert ids("push") == ["her-lite-push-50", "her-lite-push-beats-random", "her-lite-push-one-worker-5000"]
    assert ids("smoke") == [c.id for c in claims]  # it runs every cell
    # The README's tour runs A3C and random on CartPole: the claim comparing ICM with A3C there is quick's.
    tour = load_experiment("fig11-lite")
    assert [c.id for c in profile_claims(tour, "tour", experiment_claims(tour))] == ["fig11-lite-a3c-dense-learns"]
    # A claim on a cell no profile runs stays in every report, where it says "not run".
    orphan = dataclasses.replace(claims[0], id="orphan", algorithm="nothing")
    assert "orphan" in [c.id for c in profile_claims(exp, "quick", [orphan])]
