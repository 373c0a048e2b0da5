import pytest

from harness import registry
from harness.envs import FAMILIES
from harness.errors import InputError
from harness.resolve import resolve
from harness.spec import RunSpec, builtin_experiments, load_experiment, parse_experiment, parse_sets, run_id


@pytest.fixture
def reg(test_plugins):
    return registry.load()


def test_resolve_fills_every_default(reg):
    spec, config = resolve(RunSpec("counter", "fetch-pick-place", "sparse"), reg)
    assert spec.episodes == 10 and spec.steps is None
    assert spec.eval_episodes == 5
    assert spec.config == {"lr": 0.1, "layers": 2, "freeze": False, "tag": "x", "delay": 0.0}
    assert config.lr == 0.1


def test_config_strings_are_typed(reg):
    spec, config = resolve(RunSpec("counter", "fetch-pick-place", "sparse", config={"lr": "0.5", "layers": "3", "freeze": "true"}), reg)
    assert (config.lr, config.layers, config.freeze) == (0.5, 3, True)


def test_run_id_is_stable_and_depends_on_every_field(reg):
    base, _ = resolve(RunSpec("counter", "fetch-pick-place", "sparse"), reg)
    explicit, _ = resolve(RunSpec("counter", "fetch-pick-place", "sparse", episodes=10, config={"lr": "0.1"}), reg)
    assert run_id(base) == run_id(explicit)  # defaults spelled out: same resolved spec, same id
    others = [
        RunSpec("counter", "fetch-pick-place", "sparse", seed=1),
        RunSpec("counter", "fetch-pick-place", "sparse", episodes=11),
        RunSpec("counter", "fetch-pick-place", "sparse", eval_every=2),
        RunSpec("counter", "fetch-pick-place", "sparse", eval_episodes=6),
        RunSpec("counter", "fetch-pick-place", "sparse", config={"tag": "y"}),
    ]
    ids = {run_id(resolve(s, reg)[0]) for s in others}
    assert len(ids) == len(others) and run_id(base) not in ids


def test_run_id_value_is_pinned():
    # A literal, so that a change to the hashing scheme (which would orphan stored runs) is seen.
    spec = RunSpec("expert", "fetch-pick-place", "sparse", 0, episodes=100, eval_every=10, config={})
    assert run_id(spec) == "expert_fetch-pick-place_sparse_s0_423b6fe30ec2"


@pytest.mark.parametrize(
    "spec, message",
    [
        (RunSpec("nope", "fetch-pick-place", "sparse"), "unknown algorithm 'nope'"),
        (RunSpec("counter", "moon", "sparse"), "unknown env 'moon'"),
        (RunSpec("counter", "fetch-pick-place", "soggy"), "unknown reward 'soggy'"),
        (RunSpec("counter", "fetch-pick-place", "dense"), "counter does not support reward 'dense'"),
        (RunSpec("counter", "fetch-pick-place", "sparse", episodes=0), "episodes must be positive"),
        (RunSpec("counter", "fetch-pick-place", "sparse", episodes=-3), "episodes must be positive"),
        (RunSpec("counter", "fetch-pick-place", "sparse", episodes=5, steps=5), "not both"),
        (RunSpec("counter", "fetch-pick-place", "sparse", steps=5), "takes its budget in episodes"),
        (RunSpec("counter", "fetch-pick-place", "sparse", seed=-1), "seed must be"),
        (RunSpec("counter", "fetch-pick-place", "sparse", eval_every=0), "eval_every must be positive"),
        (RunSpec("expert", "fetch-pick-place", "sparse", eval_episodes=5), "expert does not take eval_episodes"),
        (RunSpec("counter", "fetch-pick-place", "sparse", config={"lrr": "1"}), "unknown config key 'lrr' for counter; known keys: lr"),
        (RunSpec("expert", "fetch-pick-place", "sparse", config={"lr": "1"}), "it takes no config keys"),
        (RunSpec("counter", "fetch-pick-place", "sparse", config={"lr": "fast"}), "'lr' of counter expects float"),
        (RunSpec("counter", "fetch-pick-place", "sparse", config={"layers": "2.5"}), "'layers' of counter expects int"),
        (RunSpec("counter", "fetch-pick-place", "sparse", config={"freeze": "maybe"}), "'freeze' of counter expects bool"),
        (RunSpec("counter", "fetch-pick-place", "sparse", config={"layers": True}), "'layers' of counter expects int"),
        (RunSpec("counter", "fetch-pick-place", "sparse", config={"tag": 3}), "'tag' of counter expects str"),
    ],
)
def test_bad_specs_are_refused_with_one_sentence(reg, spec, message):
    with pytest.raises(InputError, match=message) as err:
        resolve(spec, reg)
    assert "\n" not in str(err.value)


def test_parse_sets():
    assert parse_sets(["a=1", "b = x=y"]) == {"a": "1", "b": "x=y"}
    with pytest.raises(InputError, match="KEY=VALUE"):
        parse_sets(["novalue"])


GOOD = """
name = "t"
seeds = 2
[[grid]]
algorithms = ["counter"]
env = "fetch-pick-place"
rewards = ["sparse"]
[[grid]]
algorithms = ["flaky"]
env = "fetch-pick-place"
rewards = ["sparse", "dense"]
[profiles.quick]
episodes = 4
config = {lr = 0.2}
[profiles.quick.algorithms.flaky]
episodes = 2
config = {tag = "f"}
"""


def test_experiment_grid_expands_with_profile_overrides(reg):
    exp = parse_experiment(GOOD, "t.toml")
    runs = exp.runs()
    assert [(r.algorithm, r.reward, r.seed) for r in runs] == [
        ("counter", "sparse", 0), ("counter", "sparse", 1),
        ("flaky", "sparse", 0), ("flaky", "sparse", 1), ("flaky", "dense", 0), ("flaky", "dense", 1),
    ]  # fmt: skip
    assert runs[0].episodes == 4 and runs[0].config == {"lr": 0.2}
    assert runs[2].episodes == 2 and runs[2].config == {"lr": 0.2, "tag": "f"}
    assert len(exp.runs(seeds=3)) == 9
    for r in runs:
        resolve(r, reg)


def test_an_algorithm_may_run_seeds_of_its_own_in_a_profile(reg):
    exp = parse_experiment(GOOD.replace('episodes = 2\nconfig = {tag = "f"}', 'episodes = 2\nseeds = 1\nconfig = {tag = "f"}'), "t.toml")
    assert [(r.algorithm, r.seed) for r in exp.runs()] == [("counter", 0), ("counter", 1), ("flaky", 0), ("flaky", 0)]
    assert len(exp.runs(seeds=3)) == 9  # --seeds sets every algorithm's
    assert [r.seed for r in load_experiment("fig12").runs("thesis") if r.algorithm == "ddpg-her"] == [0, 1, 2, 3, 4]
    with pytest.raises(InputError, match="seeds of flaky in profile quick of experiment file t.toml must be positive"):
        parse_experiment(GOOD.replace('episodes = 2\nconfig = {tag = "f"}', 'episodes = 2\nseeds = 0\nconfig = {tag = "f"}'), "t.toml")


@pytest.mark.parametrize(
    "text, message",
    [
        ("name = ", "not valid TOML"),
        ('name = "t"\n[profiles.quick]\nepisodes = 1', "has no 'grid'"),
        (GOOD.replace("seeds = 2", 'seeds = 2\ncolour = "red"'), "unknown key 'colour'"),
        (GOOD.replace("episodes = 4", "episods = 4"), "unknown key 'episods'"),
        (GOOD.replace('env = "fetch-pick-place"', 'environment = "x"', 1), "needs exactly"),
        (GOOD.replace('algorithms = ["counter"]', "algorithms = []"), "non-empty list"),
        (GOOD.replace("seeds = 2", "seeds = 0"), "must be positive"),
    ],
)
def test_malformed_experiments_are_refused(text, message):
    with pytest.raises(InputError, match=message):
        parse_experiment(text, "t.toml")


def test_unknown_profile_and_experiment():
    with pytest.raises(InputError, match="has no profile 'huge'"):
        load_experiment("references").runs("huge")
    known = "cortex, curiosity-control, e2e-ablation, fig11, fig11-lite, fig12, her-lite, references"
    with pytest.raises(InputError, match=f"unknown experiment 'fig99'; known experiments: {known}"):
        load_experiment("fig99")


@pytest.mark.parametrize("name", builtin_experiments())
def test_builtin_experiments_resolve_in_every_profile(reg, name):
    exp = load_experiment(name)
    assert {"smoke", "quick"} <= set(exp.profiles)
    # a thesis profile where the thesis ran these envs (fig11-lite carries its claims to envs it never ran)
    assert ("thesis" in exp.profiles) == any(FAMILIES[g.env].thesis_budget is not None for g in exp.grids)
    for profile in exp.profiles:
        runs = exp.runs(profile)
        assert len(runs) == len({run_id(resolve(r, reg)[0]) for r in runs})


def test_fig12_profiles_keep_the_thesis_budgets(reg):
    thesis = {r.algorithm: resolve(r, reg)[0] for r in load_experiment("fig12").runs("thesis")}
    assert thesis["bc-e2e"].episodes == 20000
    assert thesis["bc-separate-freeze"].config["approach_episodes"] == 2500
    assert (thesis["bc-sequential"].config["manipulate_episodes"], thesis["bc-sequential"].config["retract_episodes"]) == (2000, 3000)
    assert all(s.eval_episodes == 100 for s in thesis.values())


# ---------------------------------------------------------------- runs that need runs


def _chain(needs_of: dict[str, str | None]) -> registry.Registry:
    """Plugins a, b, c, ... where `needs_of[x]` names the one algorithm x needs (same seed)."""
    from dataclasses import dataclass

    from harness.plugin import Algorithm

    @dataclass(frozen=True)
    class Empty:
        pass

    def needs(name: str):
        other = needs_of[name]
        return None if other is None else (lambda spec, config: {"dep": RunSpec(other, "fetch-pick-place", "sparse", spec.seed)})

    algos = {
        n: Algorithm(n, {"fetch-pick-place": ("sparse",)}, Empty, lambda ctx: {}, needs=needs(n)) for n in needs_of
    }  # fmt: skip
    return registry.Registry(algos, {})


def test_needed_runs_come_in_waves_deepest_first_each_once():
    from harness.resolve import dependencies

    reg = _chain({"a": "b", "b": "c", "c": None, "d": "c"})
    specs = [resolve(RunSpec(n, "fetch-pick-place", "sparse", seed), reg)[0] for n in ("a", "d") for seed in (0, 1)]
    waves = dependencies(specs, reg)
    assert [[(s.algorithm, s.seed) for s in wave] for wave in waves] == [[("c", 0), ("c", 1)], [("b", 0), ("b", 1)]]
    assert dependencies([resolve(RunSpec("c", "fetch-pick-place", "sparse"), reg)[0]], reg) == []


def test_plugins_whose_needs_form_a_cycle_are_one_sentence():
    from harness.resolve import dependencies

    reg = _chain({"x": "y", "y": "x"})
    with pytest.raises(InputError, match="form a cycle"):
        dependencies([resolve(RunSpec("x", "fetch-pick-place", "sparse"), reg)[0]], reg)


def test_an_experiment_file_may_not_take_a_builtin_name(tmp_path):
    """Its tables would replace the built-in's in the store; the same file as the built-in is fine."""
    from harness.spec import EXPERIMENTS

    text = (EXPERIMENTS / "references.toml").read_text()
    same = tmp_path / "same.toml"
    same.write_text(text)
    assert load_experiment(str(same)).name == "references"
    other = tmp_path / "mine.toml"
    other.write_text(text.replace("seeds = 3", "seeds = 2", 1))
    with pytest.raises(InputError, match="named 'references' like a built-in experiment"):
        load_experiment(str(other))
    own = tmp_path / "own.toml"
    own.write_text(text.replace('name = "references"', 'name = "my-references"\nclaims = "references"', 1))
    exp = load_experiment(str(own))
    assert (exp.name, exp.judged_as) == ("my-references", "references")


def test_a_profile_may_run_some_cells_with_the_same_specs(reg):
    text = GOOD + '\n[profiles.part]\ncells = ["flaky/fetch-pick-place/dense"]\nepisodes = 2\n'
    exp = parse_experiment(text, "t.toml")
    part = exp.runs("part")
    assert [(r.algorithm, r.reward, r.seed) for r in part] == [("flaky", "dense", 0), ("flaky", "dense", 1)]
    with pytest.raises(InputError, match="names the cell 'flaky/mario'"):
        parse_experiment(text.replace("flaky/fetch-pick-place/dense", "flaky/mario"), "t.toml")


def test_the_tour_profile_runs_the_quick_profiles_own_specs(reg):
    exp = load_experiment("fig11-lite")
    quick = {run_id(resolve(s, reg)[0]) for s in exp.runs("quick")}
    tour = [run_id(resolve(s, reg)[0]) for s in exp.runs("tour")]
    assert len(tour) == 8 and set(tour) <= quick  # the README's first command compares with committed runs of these ids
