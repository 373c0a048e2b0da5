"""The temporal cortex: a learned sequencer over frozen bc-separate-freeze behaviours, on real Fetch."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from algorithms import bc_policy
from algorithms import sequencer_env as se
from algorithms import temporal_cortex as tc
from conftest import CLOCK, cli, tree_digest
from harness import registry, runner
from harness.envs import fetch
from harness.resolve import resolve
from harness.spec import RunSpec
from harness.store import Store

BC_FAST = {"approach_episodes": 6, "manipulate_episodes": 3, "retract_episodes": 3}
CX_FAST = {"bc_approach_episodes": 4, "bc_manipulate_episodes": 2, "bc_retract_episodes": 2, "bc_eval_every": 2, "bc_eval_episodes": 2}


def execute(root: Path, algorithm: str, reward: str = "sparse", episodes: int = 6, eval_every: int = 3, **config):
    spec, _ = resolve(
        RunSpec(algorithm, "fetch-pick-place", reward, seed=0, episodes=episodes, eval_every=eval_every, eval_episodes=2, config=config),
        registry.load(),
    )
    out = runner.execute(spec, str(root))
    assert out.status == "done", out.error
    return out, Store(root).run_dir(out.run_id)


@pytest.fixture(scope="module")
def behaviours(tmp_path_factory) -> Path:
    """A finished (tiny) bc-separate-freeze run's checkpoint."""
    _, folder = execute(tmp_path_factory.mktemp("bc"), "bc-separate-freeze", episodes=12, eval_every=6, lr=1e-3, **BC_FAST)
    return folder / "checkpoint.pt"


def rows(folder: Path) -> list[dict]:
    return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader((folder / "metrics.csv").open())]


def test_the_sequencers_action_switches_the_executing_behaviour(behaviours):
    net = se.load_behaviours(behaviours, 128)
    env = se.SequencerEnv("sparse", net, decide_every=1, run_seed=0, workers=1, decide="every")
    raw = fetch.make_env("sparse")
    reached = []
    for choice, name in enumerate(se.CHOICES):
        env.begin(123)
        obs, _ = raw.reset(seed=123)
        expected = np.empty(fetch.ACTION_DIM, dtype=np.float32)
        with torch.no_grad():
            expected[:3] = net(torch.from_numpy(fetch.policy_input(obs)), name).numpy()
        expected[3] = fetch.GRIPPER[se.PHASES[choice]]
        env.step(choice)
        after, *_ = raw.step(np.clip(expected, -1, 1))
        assert env.trace == [choice]
        np.testing.assert_array_equal(env.obs["observation"], after["observation"])  # that head, that gripper command, executed
        reached.append(env.obs["observation"][:3].copy())
    # the three behaviours move the gripper differently from the same state
    assert not np.allclose(reached[0], reached[1]) and not np.allclose(reached[1], reached[2])
    assert env.trace == [2] and se.run_length([1, 1, 0, 2, 2, 2]) == "M2 A1 R3"
    raw.close()
    env.close()


@pytest.fixture(scope="module")
def cortex_runs(behaviours, tmp_path_factory):
    """The same one-worker spec twice, in two stores (dense), with the behaviours named by path."""
    return [
        execute(tmp_path_factory.mktemp(f"cx{i}"), "temporal-cortex", "dense", episodes=6, behaviours=str(behaviours), workers=1, lr=1e-2)
        for i in range(2)
    ]


def test_behaviour_weights_do_not_change_while_the_sequencer_trains(behaviours, cortex_runs):
    before = torch.load(behaviours, weights_only=True)["model"]
    (out, folder), _ = cortex_runs
    assert out.summary["behaviours_sha256"] == se.weights_sha256(behaviours)  # the behaviours' weights unchanged
    final = torch.load(folder / "checkpoint.pt", weights_only=True)["model"]
    tc.Sequencer(131, 32).load_state_dict(final)  # the saved model is the sequencer alone: behaviours are not in it
    net = se.load_behaviours(behaviours, 128)
    assert all(not p.requires_grad for p in net.parameters())
    assert all(torch.equal(net.state_dict()[k], before[k]) for k in before)
    torch.manual_seed(0)  # hogwild's initialisation: the sequencer itself did learn
    fresh = tc.Sequencer(131, 32).state_dict()
    assert any(not torch.equal(fresh[k], final[k]) for k in final)


def test_cortex_run_logs_success_and_the_chosen_sequence(cortex_runs):
    (out, folder), _ = cortex_runs
    r = rows(folder)
    assert [row["episode"] for row in r] == ["0", "3", "6"] and r[-1]["env_step"] == "300"
    assert out.summary["episodes"] == 6 and out.summary["env_steps"] == 300 and 0 <= out.summary["success_rate"] <= 1
    seqs = json.loads((folder / tc.SEQUENCES).read_text())
    assert len(seqs) == 3 and all(len(s["chosen"]) == fetch.EPISODE_STEPS == len(s["scripted_phase"]) for s in seqs)
    assert set(seqs[-1]["chosen"]) <= set(se.NAMES) and seqs[-1]["sequence"] == r[-1]["sequence"]
    assert out.summary["decide"] == "events" and out.summary["decisions"] == 6 * 3
    assert sum(int(part[1:]) for part in r[-1]["sequence"].split()) == fetch.EPISODE_STEPS


def test_one_worker_cortex_is_deterministic(cortex_runs):
    (a, fa), (b, fb) = cortex_runs
    assert a.run_id == b.run_id and rows(fa) == rows(fb)
    assert {k: v for k, v in a.summary.items() if k not in CLOCK} == {k: v for k, v in b.summary.items() if k not in CLOCK}
    assert (fa / tc.SEQUENCES).read_text() == (fb / tc.SEQUENCES).read_text()


class ExpertHeads:
    """Behaviours that move as the scripted expert does in their phase: a known-good set of heads."""

    def __call__(self, env: se.SequencerEnv):
        def motion(choice: int, obs: dict) -> np.ndarray:
            phase = fetch.Phase.HOLD if choice == se.HOLD else se.PHASES[choice]
            return bc_policy.to_action(phase, fetch.scripted_motion(phase, obs), e2e=False)

        env.motion = motion
        return env


def play(env: se.SequencerEnv, choices: list[int], seed: int = 7) -> list[tuple[float, bool]]:
    env.begin(seed)
    return [env.step(c)[1:3] for c in choices]


@pytest.mark.parametrize("reward, good, bad", [("dense", [1.0, 1.0, 1.0], [-1.0, -1.0, -1.0]), ("sparse", [-1.0, -1.0, 10.0], [-1.0] * 3)])
def test_events_mode_decides_at_the_scripted_phase_exits_with_the_authors_rewards(behaviours, reward, good, bad):
    env = ExpertHeads()(se.SequencerEnv(reward, se.load_behaviours(behaviours, 128), 5, run_seed=0, workers=1))
    # the hand-coded order: three decisions, the episode ends at the third, and it succeeds
    assert play(env, [0, 1, 2]) == [(r, i == 2) for i, r in enumerate(good)]
    assert len(env.trace) == fetch.EPISODE_STEPS and env.info["is_success"] == 1.0
    letters = [part[0] for part in se.run_length(env.trace).split()]
    assert letters == ["A", "M", "R", "H"]
    # each switch happens at the step where the scripted detector leaves the phase
    for code in (1, 2, se.HOLD):
        assert env.trace.index(code) == env.phases.index(code)
    assert se.agreement(env.trace, env.phases) == 1.0
    # retract first: approach's exit never comes, the later decisions run no steps and are failures
    assert play(env, [2, 0, 1]) == [(r, i == 2) for i, r in enumerate(bad)]
    assert se.run_length(env.trace) == "R50" and env.info["is_success"] == 0.0
    env.close()


def test_every_mode_decides_every_decide_every_steps(behaviours, tmp_path):
    out, folder = execute(
        tmp_path, "temporal-cortex", "dense", episodes=2, eval_every=2, behaviours=str(behaviours), workers=1, decide="every"
    )
    assert out.summary["decide"] == "every" and out.summary["decisions"] == 2 * 10 and out.summary["env_steps"] == 100
    assert "H" not in rows(folder)[-1]["sequence"]  # no scripted hold in this mode


@pytest.mark.slow
def test_without_a_checkpoint_the_runner_runs_the_bc_run_it_needs_first(tmp_path):
    out, _ = execute(tmp_path, "temporal-cortex", "sparse", episodes=2, eval_every=2, workers=1, **CX_FAST)
    deps = sorted(p for p in (tmp_path / "runs").iterdir() if p.name.startswith("bc-separate-freeze_"))
    assert len(deps) == 1 and Store(tmp_path).summary(deps[0].name) is not None  # a run of its own, complete
    assert out.summary["behaviours"] == f"run {deps[0].name}" and out.summary["behaviour_episodes"] == 8
    assert list(csv.DictReader((deps[0] / "metrics.csv").open()))[-1]["stage"] == "final"
    assert out.summary["behaviours_sha256"] == se.weights_sha256(deps[0] / "checkpoint.pt")
    # the other reward of the same seed: the same run, not trained again
    before = tree_digest(deps[0])
    other, _ = execute(tmp_path, "temporal-cortex", "dense", episodes=2, eval_every=2, workers=1, **CX_FAST)
    assert other.summary["behaviours"] == out.summary["behaviours"] and tree_digest(deps[0]) == before
    # other bc budgets are another run
    third, _ = execute(tmp_path, "temporal-cortex", "dense", episodes=2, eval_every=2, workers=1, **{**CX_FAST, "bc_retract_episodes": 3})
    assert third.summary["behaviours"] != out.summary["behaviours"]
    assert len([p for p in (tmp_path / "runs").iterdir() if p.name.startswith("bc-separate-freeze_")]) == 2
    # a complete run whose checkpoint the store does not keep (as in a committed store) is never
    # overwritten: it is trained again into rebuilt/, to the same weights
    (deps[0] / "checkpoint.pt").unlink()
    kept = tree_digest(deps[0])
    fourth, _ = execute(tmp_path, "temporal-cortex", "sparse", episodes=4, eval_every=2, workers=1, **CX_FAST)
    assert tree_digest(deps[0]) == kept
    assert (tmp_path / "rebuilt" / "runs" / deps[0].name / "checkpoint.pt").is_file()
    assert fourth.summary["behaviours_sha256"] == out.summary["behaviours_sha256"]
    assert any("trained again into rebuilt/ (figures identical" in n for n in fourth.notes), fourth.notes


@pytest.mark.slow
def test_a_sweep_runs_a_needed_run_once_before_the_runs_that_need_it(tmp_path):
    reg = registry.load()
    specs = [
        resolve(RunSpec("temporal-cortex", "fetch-pick-place", r, 0, 2, None, 2, 2, {"workers": 1, **CX_FAST}), reg)[0]
        for r in ("dense", "sparse")
    ]
    outcomes = runner.sweep(specs, str(tmp_path), workers=2, progress=False)
    assert [o.status for o in outcomes] == ["done", "done"], [o.error for o in outcomes]
    deps = [p.name for p in (tmp_path / "runs").iterdir() if p.name.startswith("bc-separate-freeze_")]
    assert len(deps) == 1 and {o.summary["behaviours"] for o in outcomes} == {f"run {deps[0]}"}


def test_two_workers_share_the_budget(behaviours, tmp_path):
    out, folder = execute(tmp_path, "temporal-cortex", "sparse", episodes=4, eval_every=4, behaviours=str(behaviours.parent), workers=2)
    # Hogwild workers may each start a last segment when the counter says one is left (as in A3C)
    assert 4 <= out.summary["episodes"] <= 5 and out.summary["env_steps"] == 50 * out.summary["episodes"]
    assert rows(folder)[-1]["train_success"] != ""


def bad(root: Path, *sets: str) -> str:
    before = tree_digest(root)
    r = cli(
        "run",
        "temporal-cortex",
        "--env",
        "fetch-pick-place",
        "--episodes",
        "2",
        "--results",
        str(root),
        *[a for s in sets for a in ("--set", s)],
    )
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert tree_digest(root) == before and not (root / "runs").exists()
    return r.stderr


def test_missing_behaviour_checkpoint_is_one_sentence_exit_2(tmp_path):
    assert "behaviour checkpoint" in bad(tmp_path, f"behaviours={tmp_path / 'nowhere' / 'checkpoint.pt'}")
    assert "does not exist" in bad(tmp_path, f"behaviours={tmp_path}")  # a folder without a checkpoint.pt


def test_mismatched_behaviour_checkpoint_is_one_sentence_exit_2(behaviours, tmp_path):
    assert "another network shape" in bad(tmp_path, f"behaviours={behaviours}", "behaviour_hidden=64")
    e2e = tmp_path / "e2e"
    _, folder = execute(e2e, "bc-e2e", episodes=2, eval_every=2)
    assert "is from bc-e2e, not bc-separate-freeze" in bad(tmp_path, f"behaviours={folder}")
    assert "has not learned manipulate, retract yet" in bad(tmp_path, f"behaviours={behaviours.parent / 'stage-approach.pt'}")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    assert "cannot be read" in bad(tmp_path, f"behaviours={junk}")
    assert "decide_every must divide" in bad(tmp_path, "decide_every=7")
    assert "decide of temporal-cortex must be one of events, every" in bad(tmp_path, "decide=sometimes")


def test_behaviours_hash_is_of_the_weights_not_the_file_bytes(tmp_path, behaviours):
    """The same weights saved twice (torch.save's bytes differ with the file name) hash the same."""
    from harness import checkpoint

    state = torch.load(behaviours, weights_only=True)
    for name in ("one.pt", "two.pt"):
        checkpoint.save(tmp_path / name, state)
    assert se.weights_sha256(tmp_path / "one.pt") == se.weights_sha256(tmp_path / "two.pt") == se.weights_sha256(behaviours)
    state["model"] = {k: v + 1 for k, v in state["model"].items()}
    checkpoint.save(tmp_path / "three.pt", state)
    assert se.weights_sha256(tmp_path / "three.pt") != se.weights_sha256(behaviours)


def changes(per_step: list[str]) -> list[tuple[int, str]]:
    return [(t, v) for t, v in enumerate(per_step) if t == 0 or per_step[t - 1] != v]


def test_recording_draws_the_chosen_behaviour_per_step(cortex_runs):
    """The run's recording: each evaluation point's first rollout, with the behaviour the sequencer
    chose at every env step and the scripted phase beside it, as sequences.json has them."""
    from test_telemetry import check_layout, layout, read, verify

    (out, folder), _ = cortex_runs
    assert verify(folder / "recording.rrd").returncode == 0
    data = read(folder / "recording.rrd")
    views = {"learning curve", "other metrics", "gripper, block and goal", "behaviour", "action (dx, dy, dz, gripper)"}
    check_layout(folder / "recording.rrd", data, views)
    assert "/rollouts/r0/scripted_phase" in layout(folder / "recording.rrd")[0]["behaviour"][1]
    seqs = json.loads((folder / tc.SEQUENCES).read_text())
    for name, key in (("behaviour", "chosen"), ("scripted_phase", "scripted_phase")):
        logged = data[f"/rollouts/r0/{name}"]
        for point in seqs:
            got = [(r["rollout_step"], r["StateChange:state"][0]) for r in logged if r["episode"] == point["episode"]]
            assert got == changes(point[key]), (name, point["episode"])
    assert len(data["/world/r0/gripper"]) >= len(seqs) * fetch.EPISODE_STEPS
    rewards = [r for r in data["/rollouts/r0/reward"] if r["episode"] == seqs[-1]["episode"]]
    assert len(rewards) == fetch.EPISODE_STEPS


def test_recorded_behaviour_is_the_choice_and_scripted_phase_the_detectors(behaviours, tmp_path):
    """With known-good heads and a wrong second choice (retract in the manipulate phase), the chosen
    behaviour and the scripted phase differ and both change: each entity must hold its own."""
    from test_telemetry import read

    from harness.telemetry import Recording, RecordOptions

    env = ExpertHeads()(se.SequencerEnv("dense", se.load_behaviours(behaviours, 128), 5, run_seed=0, workers=1))
    recording = Recording(tmp_path, "cortex-rec", fetch.FAMILY, RecordOptions(), 0, ("behaviour", "scripted_phase"))
    with recording.rollout(0, 0, episode=0, env_step=0) as rec:
        env.begin(7, rec)
        for choice in (0, 2, 1):
            env.step(choice)
    recording.close()
    chosen = [se.NAMES[c] for c in env.trace]
    scripted = [fetch.Phase(p).name.lower() for p in env.phases]
    assert chosen != scripted and len(set(chosen)) > 1 and len(set(scripted)) > 1
    data = read(recording.path)
    for name, per_step in (("behaviour", chosen), ("scripted_phase", scripted)):
        got = [(r["rollout_step"], r["StateChange:state"][0]) for r in data[f"/rollouts/r0/{name}"]]
        assert got == changes(per_step), name
