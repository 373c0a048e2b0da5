"""harness.claims on hand-made runs: the thesis's measure and the second one beside it, a compared
cell's own measure, the permutation p, `low n`, and budgets held in the claim's unit only."""

from __future__ import annotations

import math

import pytest

from harness.claims import Claim, judge, load_claims, parse_claims, readings
from harness.errors import InputError
from harness.results import ExperimentRuns, Run
from harness.spec import load_experiment


def run(algorithm: str, reward: str, seed: int, summary: dict, budget: tuple[str, int] = ("episodes", 7500)) -> Run:
    spec = {"algorithm": algorithm, "env": "fetch-pick-place", "reward": reward, "seed": seed, budget[0]: budget[1]}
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
    assert v.also is not None and v.also.verdict == "not reproduced" and v.also.ours.mean == pytest.approx(0.01)
    assert v.caveat == "low n"  # 3 seeds


def test_a_compared_cell_is_judged_on_its_own_measure_with_the_permutation_p():
    c = claim('than = { algorithm = "bc-e2e", reward = "sparse", metric = "success_rate" }\nmargin = 0.2', rule="greater")
    v = judge(c, store(SEPARATE + E2E))
    assert v.verdict == "reproduced" and v.ours.mean == pytest.approx(0.4) and v.ours.method == "welch"
    assert (v.ours.p, v.ours.p_min) == (pytest.approx(0.05), pytest.approx(0.05))
    assert "permutation p = 0.05 (the smallest possible at these seeds)" in v.why
    assert v.poi.mean == 1.0  # every separate run beats every e2e run
    without = judge(claim('than = { algorithm = "bc-e2e", reward = "sparse" }\nmargin = 0.2', rule="greater"), store(SEPARATE + E2E))
    assert without.verdict == "inconclusive" and "0 complete run(s) with retract_success" in without.why  # e2e has no stages


def test_five_seeds_carry_no_low_n():
    five = [run("bc-separate", "sparse", s, {"retract_success": 1.0, "success_rate": 0.0}) for s in range(5)]
    assert judge(claim("threshold = 0.6"), store(five)).caveat == ""


def test_a_reference_budgeted_in_episodes_does_not_make_a_steps_claim_short():
    """fig11-a3c-sparse-fails compares a3c (steps) with random (episodes): only a3c's steps count."""
    (c,) = [c for c in load_claims() if c.id == "fig11-a3c-sparse-fails"]

    def mario(algorithm: str, reward: str, budget: dict) -> list[Run]:
        spec = {"algorithm": algorithm, "env": "mario-1-1", "reward": reward, **budget}
        return [Run(f"{algorithm}{s}", spec | {"seed": s}, "complete", {"progress_mean": v}) for s, v in enumerate([0.2, 0.21, 0.22])]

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
    assert [v.verdict for v in verdicts] == ["reproduced", "not reproduced"]
    assert readings(verdicts) == (
        "Claims judged under two readings of one cell: read as `bc-e2e`: 1 reproduced (a); read as `ddpg-her`: 1 not reproduced (b). "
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
    assert v.verdict == "not reproduced" and v.ours.mean == pytest.approx(0.02), v.why
    assert "bc-e2e read at 7500 episodes on the curves of its 20000-episodes runs" in v.why
    # a run of the claim's own budget, and one that stopped (its schedule done) before it, give their summaries
    for episodes, stop in ((7500, curve[:3] + [(7500, 0.9)]), (20000, curve[:2] + [(6000, 0.9)])):
        v = judge(c, store([long_run(s, stop, episodes) for s in range(3)]))
        assert v.ours.mean == pytest.approx(0.9) and "read at" not in v.why
