"""bc-e2e's ablation factors: each does what it says, the defaults keep the stored runs' ids, runs resume."""

import csv

import numpy as np
import pytest
import torch

from algorithms import e2e_parts
from algorithms.bc_policy import E2E, LearnedController, to_action
from algorithms.reactive_bc import SCHEDULES, E2EConfig, make_net, train_e2e_episode
from harness import registry, runner
from harness.envs import fetch
from harness.envs.fetch import Phase
from harness.errors import InputError
from harness.plugin import RunContext
from harness.resolve import resolve
from harness.spec import RunSpec, load_experiment, run_id
from harness.store import Store

SCHEDULE = SCHEDULES["bc-e2e"]


def spec(**config):
    return RunSpec("bc-e2e", "fetch-pick-place", "sparse", 0, episodes=20000, eval_every=200, eval_episodes=100, config=config)


def test_defaults_keep_the_committed_run_ids():
    reg = registry.load()
    resolved, _ = resolve(spec(), reg)
    assert run_id(resolved) == "bc-e2e_fetch-pick-place_sparse_s0_3c87f97791dd"  # fig12 --profile thesis, seed 0, committed
    assert "gripper" not in resolved.config and "replay" not in resolved.config
    assert run_id(resolve(spec(gripper="learned", action_noise=0.0), reg)[0]) == run_id(resolved)  # a default said aloud
    moved = resolve(spec(gripper="scripted"), reg)[0]
    assert run_id(moved) != run_id(resolved) and moved.config["gripper"] == "scripted"


@pytest.mark.parametrize(
    "config, message", [({"gripper": "maybe"}, "gripper is one of"), ({"data": "x"}, "data one of"), ({"batch": 0}, "batch")]
)
def test_bad_factor_values_are_one_sentence(config, message):
    with pytest.raises(InputError, match=message):
        resolve(spec(**config), registry.load())


class Steps:
    """The env, remembering each step's observation before it and the action taken."""

    def __init__(self):
        self.env = fetch.make_env("sparse")
        self.seen: list[tuple[dict, np.ndarray]] = []

    def reset(self, **kw):
        self.obs, info = self.env.reset(**kw)
        return self.obs, info

    def step(self, action):
        self.seen.append((self.obs, np.array(action)))
        self.obs, *rest = self.env.step(action)
        return (self.obs, *rest)


def episode(config: E2EConfig, beta: float = 0.0, replay=None):
    torch.manual_seed(0)
    net = make_net(SCHEDULE, config)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    env, stats = Steps(), e2e_parts.PhaseStats()
    steps, learned, _ = train_e2e_episode(env, net, opt, config, 123, beta, stats, replay)
    return env, net, stats, steps


def expert_actions(seen):
    tracker = fetch.PhaseTracker()
    return [to_action(tracker.update(obs), fetch.scripted_motion(tracker.phase, obs), e2e=False) for obs, _ in seen]


def test_expert_data_lets_the_expert_act_and_learner_data_does_not():
    env, *_ = episode(E2EConfig(data="expert"))
    assert all(np.array_equal(a, e) for (_, a), e in zip(env.seen, expert_actions(env.seen), strict=True))
    env, *_ = episode(E2EConfig())
    assert not all(np.array_equal(a, e) for (_, a), e in zip(env.seen, expert_actions(env.seen), strict=True))


def test_dagger_mixes_by_beta():
    everyone = [episode(E2EConfig(data="dagger"), beta=b)[0] for b in (1.0, 0.5, 0.0)]
    shares = [np.mean([np.array_equal(a, e) for (_, a), e in zip(env.seen, expert_actions(env.seen), strict=True)]) for env in everyone]
    assert shares[0] == 1.0 and 0.2 < shares[1] < 0.8 and shares[2] < 0.2


def test_scripted_gripper_has_three_outputs_and_the_phases_gripper():
    env, net, stats, _ = episode(E2EConfig(gripper="scripted"))
    assert net.heads[E2E].out_features == 3
    tracker = fetch.PhaseTracker()
    assert all(a[3] == np.float32(fetch.GRIPPER[tracker.update(obs)]) for obs, a in env.seen)
    assert all(v is None for k, v in stats.figures(learned_gripper=False).items() if k.startswith("gripper_agree"))
    controller = LearnedController(net, (E2E,))
    obs, _ = env.reset(seed=5)
    assert controller.act(obs)[3] == np.float32(fetch.GRIPPER[Phase.APPROACH])


def test_phase_input_appends_the_trackers_phase():
    net = make_net(SCHEDULE, E2EConfig(phase_input=True))
    assert net.features[0].in_features == fetch.OBS_DIM + 4
    obs, _ = fetch.make_env("sparse").reset(seed=1)
    x = net.raw_input(obs, Phase.RETRACT)
    assert np.array_equal(x[: fetch.OBS_DIM], fetch.policy_input(obs)) and list(x[fetch.OBS_DIM :]) == [0, 0, 1, 0]


def test_normaliser_standardises_by_the_inputs_seen():
    norm = e2e_parts.Normaliser(3)
    data = np.random.default_rng(0).normal([1.0, -2.0, 5.0], [0.1, 3.0, 0.01], size=(500, 3)).astype(np.float32)
    assert torch.equal(norm(torch.from_numpy(data[0])), torch.from_numpy(data[0]))  # nothing seen yet: passed through
    for row in data:
        norm.observe(row)
    z = norm(torch.from_numpy(data)).numpy()
    assert np.allclose(z.mean(0), 0, atol=1e-4) and np.allclose(z.std(0, ddof=1), 1, atol=1e-3)
    net = make_net(SCHEDULE, E2EConfig(normalise=True))
    assert {"norm.mean", "norm.m2", "norm.count"} <= set(net.state_dict())  # a checkpoint keeps the statistics
    _, net, _, steps = episode(E2EConfig(normalise=True))
    assert int(net.norm.count) == steps


def test_replay_keeps_every_pair_and_updates_on_minibatches():
    replay = e2e_parts.Replay(fetch.OBS_DIM, 4, capacity=8)
    _, _, _, steps = episode(E2EConfig(replay=True, batch=16), replay=replay)
    assert replay.n == steps == fetch.EPISODE_STEPS and len(replay.x) >= steps  # grown past its capacity
    xb, yb = replay.sample(np.random.default_rng(0), 16)
    assert xb.shape == (16, fetch.OBS_DIM) and yb.shape == (16, 4)
    again = e2e_parts.Replay.from_state(replay.state())
    assert again.n == replay.n and np.array_equal(again.x[: again.n], replay.x[: replay.n])


def test_action_noise_moves_the_executed_action():
    quiet, noisy = episode(E2EConfig())[0], episode(E2EConfig(action_noise=0.3))[0]
    first = quiet.seen[0][1], noisy.seen[0][1]  # the same state and weights at step 0; only the noise differs
    assert not np.array_equal(*first) and np.abs(first[0] - first[1]).max() < 1.5


def test_diagnostics_shares_and_failed_phases():
    _, _, stats, steps = episode(E2EConfig())
    figures = stats.figures(learned_gripper=True)
    shares = [figures[f"train_share_{p}"] for p in e2e_parts.PHASE_NAMES]
    assert abs(sum(shares) - 1) < 1e-9 and figures["train_share_approach"] > 0
    assert 0 <= figures["gripper_agree_approach"] <= 1
    ended = [(True, Phase.HOLD), (False, Phase.APPROACH), (False, Phase.APPROACH), (False, Phase.RETRACT)]
    assert e2e_parts.failed_phases(ended) == {"failed_approach": 0.5, "failed_manipulate": 0.0, "failed_retract": 0.25, "failed_hold": 0.0}


def test_a_run_records_the_diagnostics_at_every_evaluation_point(tmp_path):
    resolved, _ = resolve(
        RunSpec("bc-e2e", "fetch-pick-place", "sparse", 0, episodes=10, eval_every=5, eval_episodes=4, config={"gripper": "scripted"}),
        registry.load(),
    )
    out = runner.execute(resolved, str(tmp_path))
    assert out.status == "done", out.error
    rows = list(csv.DictReader((Store(tmp_path).run_dir(out.run_id) / "metrics.csv").open()))
    for row in rows:
        failed = sum(float(row[f"failed_{p}"]) for p in e2e_parts.PHASE_NAMES)
        assert abs(failed - (1 - float(row["success_rate"]))) < 1e-9
    assert float(rows[1]["train_share_approach"]) > 0 and rows[1]["gripper_agree_approach"] == ""


def test_a_replay_run_stopped_after_a_checkpoint_resumes_to_the_same_numbers(tmp_path, monkeypatch):
    resolved, _ = resolve(
        RunSpec("bc-e2e", "fetch-pick-place", "sparse", 0, episodes=12, eval_every=4, eval_episodes=2, config={"replay": True, "batch": 8}),
        registry.load(),
    )
    whole = runner.execute(resolved, str(tmp_path / "whole"))
    assert whole.status == "done", whole.error

    def stop_at_7(self, done):
        if done == 7:
            raise KeyboardInterrupt  # as Ctrl-C would, after the checkpoint at episode 4

    monkeypatch.setattr(RunContext, "tick", stop_at_7)
    with pytest.raises(KeyboardInterrupt):
        runner.execute(resolved, str(tmp_path / "cut"))
    monkeypatch.undo()
    resumed = runner.execute(resolved, str(tmp_path / "cut"))
    assert resumed.status == "done" and any("resumed from its checkpoint" in n for n in resumed.notes)

    def rows(root):
        return [
            {k: v for k, v in r.items() if k != "wall_s"}
            for r in csv.DictReader((Store(root).run_dir(whole.run_id) / "metrics.csv").open())
        ]

    assert rows(tmp_path / "whole") == rows(tmp_path / "cut")


def test_the_experiment_has_one_cell_per_variant():
    exp = load_experiment("e2e-ablation")
    assert [c[0] for c in exp.cells()][:3] == ["bc-e2e:default", "bc-e2e:gripper-scripted", "bc-e2e:data-expert"]
    quick = exp.runs("quick")
    assert len(quick) == 9 * 3 and {s.config.get("gripper") for s in quick} == {None, "scripted"}
    ids = {run_id(resolve(s, registry.load())[0]) for s in quick}
    assert len(ids) == 27  # every variant a run of its own
    combined = [s for s in quick if s.variant == "phase-input-replay"]
    assert {(s.config["phase_input"], s.config["replay"], s.config["batch"]) for s in combined} == {(True, True, 64)}
    thesis = dict.fromkeys(s.variant for s in exp.runs("thesis", seeds=1))
    assert list(thesis) == ["default", "phase-input", "phase-input-replay"]
