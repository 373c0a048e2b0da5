"""ddpg-her on the real FetchPickAndPlace, a few episodes: it runs, learns from both rewards, checkpoints,
resumes bit for bit, and gives the same numbers for the same seed; its parts do what baselines' do."""

import csv
import re

import numpy as np
import pytest
import torch

from algorithms.ddpg_her import DDPGHERConfig, Learner, Progress, train_episode
from algorithms.her_replay import Normaliser
from harness import registry, runner
from harness.envs import fetch
from harness.errors import InputError
from harness.plugin import RunContext
from harness.resolve import resolve
from harness.spec import RunSpec
from harness.store import Store

# Small but real: training starts after the second episode, two update rounds of 8 minibatches of 32.
FAST = {"learning_starts": 100, "gradient_steps": 8, "batch_size": 32}


def spec(reward="sparse", episodes=6, **config):
    return resolve(
        RunSpec(
            "ddpg-her", "fetch-pick-place", reward, seed=0, episodes=episodes, eval_every=3, eval_episodes=2, config={**FAST, **config}
        ),
        registry.load(),
    )[0]


def rows(root, run_id):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader((Store(root).run_dir(run_id) / "metrics.csv").open())]


def checkpoint(root, run_id):
    return torch.load(Store(root).run_dir(run_id) / "checkpoint.pt", weights_only=True)  # plain values and tensors only


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    root = tmp_path_factory.mktemp("whole")
    out = runner.execute(spec(), str(root))
    assert out.status == "done", out.error
    return root, out


def test_a_run_trains_and_evaluates_on_the_runs_seeds(whole):
    root, out = whole
    got = rows(root, out.run_id)
    assert [r["episode"] for r in got] == ["0", "3", "6"] and got[-1]["env_step"] == "300"
    assert [r["updates"] for r in got] == ["0", "0", "16"]  # rounds after episodes 4 and 6 (2: num_timesteps not > 100)
    assert got[0]["critic_loss"] == "" and float(got[-1]["critic_loss"]) > 0
    assert (
        out.summary["episodes"] == 6 and out.summary["env_steps"] == 300 and out.summary["success_rate"] == float(got[-1]["success_rate"])
    )
    assert 0 < out.summary["busy_s"] < 10 * out.summary["wall_s"]  # its CPU time (harness/cputime.py), for `rrlbench estimate`
    ckpt = checkpoint(root, out.run_id)
    assert ckpt["progress"]["episodes"] == 6 and ckpt["buffer"]["n"] == 6 and ckpt["buffer"]["u"].shape == (6, 50, 4)  # sized to the budget
    assert ckpt["buffer"]["o"].shape == (6, 51, 25) and ckpt["buffer"]["g"].shape == (6, 50, 3)


def test_same_seed_same_numbers(whole, tmp_path):
    root, out = whole
    again = runner.execute(spec(), str(tmp_path))
    assert again.run_id == out.run_id and rows(tmp_path, again.run_id) == rows(root, out.run_id)
    a, b = checkpoint(root, out.run_id)["nets"], checkpoint(tmp_path, again.run_id)["nets"]
    assert all(torch.equal(a[n][k], b[n][k]) for n in a for k in a[n])


def test_a_stopped_run_resumes_bit_for_bit(whole, tmp_path, monkeypatch):
    root, out = whole

    def stop_at_4(self, done):
        if done == 4:
            raise KeyboardInterrupt  # as Ctrl-C would, after the checkpoint at episode 3, between two episodes of a round

    monkeypatch.setattr(RunContext, "tick", stop_at_4)
    with pytest.raises(KeyboardInterrupt):
        runner.execute(spec(), str(tmp_path))
    assert checkpoint(tmp_path, out.run_id)["progress"]["episodes"] == 3
    carried = checkpoint(tmp_path, out.run_id)["resume_meta"]["cpu_s"]
    monkeypatch.undo()
    resumed = runner.execute(spec(), str(tmp_path))
    assert resumed.status == "done" and any("resumed from its checkpoint" in n for n in resumed.notes)
    assert resumed.summary is not None and resumed.summary["busy_s"] > carried[0] > 0  # the CPU time before the stop counts
    assert rows(tmp_path, out.run_id) == rows(root, out.run_id)
    a, b = checkpoint(root, out.run_id), checkpoint(tmp_path, out.run_id)
    assert all(torch.equal(a["nets"][n][k], b["nets"][n][k]) for n in a["nets"] for k in a["nets"][n])
    assert all(torch.equal(a["buffer"][k], b["buffer"][k]) for k in a["buffer"] if isinstance(a["buffer"][k], torch.Tensor))
    assert a["rng"] == b["rng"] and all(torch.equal(a["o_stats"][k], b["o_stats"][k]) for k in ("sum", "sumsq"))


def test_dense_reward_is_the_envs_and_relabelled_with_it(tmp_path):
    out = runner.execute(spec("dense", episodes=2, normalise=False), str(tmp_path))
    assert out.status == "done", out.error
    learner = her_learner("dense")
    s = learner.buffer.sample(learner.rng, 256, learner.future_p, "future")
    r = learner.compute_reward(s["ag2"], s["g"], None)
    assert (r <= 0).all() and not set(np.unique(r)) <= {-1.0, 0.0}  # minus the block's distance to the goal


def her_learner(reward="sparse", episodes=2, **config):
    """A Learner on the real env with `episodes` explored episodes stored (no updates)."""
    env = fetch.make_goal_env(fetch.FAMILY, reward)
    learner = Learner(DDPGHERConfig(**{"gradient_steps": 0, **config}), env, 0, 10)
    p = Progress()
    for _ in range(episodes):
        train_episode(env, learner, 0, p)
    return learner


def test_future_goals_are_later_achieved_goals_of_the_same_episode():
    learner = her_learner(episodes=3)
    buf, rng = learner.buffer, np.random.default_rng(1)
    s = buf.sample(rng, 4000, learner.future_p, "future")
    # every sampled goal is the episode's own goal or an achieved goal at a later instant of the same episode
    kept = relabelled = 0
    for i in range(0, 4000, 7):
        hits = [(e, t) for e in range(buf.n) for t in range(buf.steps) if np.array_equal(buf.o[e, t], s["o"][i])]
        e, t = hits[0]
        if np.array_equal(s["g"][i], buf.g[e, t]):
            kept += 1
        else:
            later = [k for k in range(t + 1, buf.steps + 1) if np.array_equal(buf.ag[e, k], s["g"][i])]
            assert later, "a relabelled goal is an achieved goal of a later instant"
            relabelled += 1
        assert np.array_equal(s["o2"][i], buf.o[e, t + 1]) and np.array_equal(s["ag2"][i], buf.ag[e, t + 1])
    assert 0.7 < relabelled / (kept + relabelled) < 0.9  # 1 - 1/(1 + k) = 0.8 (the block rarely moves: ag at t' may equal g)


def test_normaliser_is_baselines():
    norm = Normaliser(2, eps=0.01, clip=5.0)
    v = np.array([[1.0, 3.0], [3.0, 3.0]])
    norm.update(v)
    # the count starts at 1 (baselines' count_tf is initialised to ones): mean = sum / 3, std at least eps
    assert np.allclose(norm.mean, [4 / 3, 2.0]) and np.allclose(norm.std, [np.sqrt(10 / 3 - 16 / 9), np.sqrt(6 - 4)])
    assert np.allclose(norm(np.array([[100.0, 2.0]])), [[5.0, 0.0]])  # clipped at norm_clip


def test_the_target_moves_once_per_cycle_by_one_minus_polyak(tmp_path):
    learner = her_learner(episodes=2)
    before = [p.clone() for p in learner.critic_target.parameters()]
    learner.update()
    assert all(torch.equal(a, b) for a, b in zip(before, learner.critic_target.parameters(), strict=True))  # "cycle": not per update
    main = [p.clone() for p in learner.critic.parameters()]
    learner.blend()
    for old, new, m in zip(before, learner.critic_target.parameters(), main, strict=True):
        assert torch.allclose(new, 0.95 * old + 0.05 * m, atol=1e-7)


def test_the_critics_target_is_clipped_to_minus_one_over_one_minus_gamma():
    learner = her_learner(episodes=2)
    assert learner.clip_return == pytest.approx(50.0)
    with torch.no_grad():  # a target critic that says -1000 everywhere: the target clips to -50
        learner.critic_target.net[-1].bias.fill_(-1000.0)
    x = torch.zeros(4, 28)
    y = (torch.full((4, 1), -1.0) + 0.98 * learner.critic_target(x, learner.actor_target(x))).clamp_(-learner.clip_return, 0.0)
    assert torch.all(y == -50.0)


def test_sb3_like_settings_stay_reachable(tmp_path):
    out = runner.execute(
        spec(
            episodes=4,
            target_update="step",
            joint_update=False,
            clip_target=False,
            action_l2=0.0,
            random_eps=0.0,
            goal_stats="env",
            inputs="obs-achieved-goal",
            init="torch",
        ),
        str(tmp_path),
    )
    assert out.status == "done", out.error
    nets = checkpoint(tmp_path, out.run_id)["nets"]
    assert nets["actor"]["net.0.weight"].shape == (256, 31)  # (o, achieved goal, g)


@pytest.mark.parametrize(
    "config, message",
    [
        ({"gamma": 1.5}, "gamma in (0, 1] and polyak in [0, 1)"),
        ({"random_eps": 1.5}, "random_eps must be in [0, 1]"),
        ({"target_update": "sometimes"}, "target_update is one of cycle, step"),
        ({"batch_size": 0}, "batch_size, hidden, layers and train_every must be positive"),
        ({"buffer_size": 10}, "buffer_size must hold one episode"),
        ({"buffer_size": 2_000_000}, "and at most 1000000"),
        ({"noise_std": -0.1}, "must be at least 0"),
        ({"goal_selection": "past"}, "goal_selection is one of future, final, episode, none"),
    ],
)
def test_bad_config_is_one_sentence(config, message):
    with pytest.raises(InputError, match=re.escape(message)):
        spec(**config)


@pytest.mark.slow
def test_it_learns_fetch_reach_on_a_seed_outside_the_committed_store(tmp_path):
    """her-lite's FetchReach claim, on a seed the committed store does not hold (its runs are seeds 0-4): at
    the quick profile's settings, 90% of 50 evaluation episodes within its 200 episodes (about 2 min)."""
    reach = resolve(RunSpec("ddpg-her", "fetch-reach", "sparse", seed=7, episodes=200, eval_every=10, eval_episodes=50), registry.load())[0]
    out = runner.execute(reach, str(tmp_path))
    assert out.status == "done", out.error
    best = max(float(r["success_rate"]) for r in rows(tmp_path, out.run_id))
    assert best >= 0.9 and out.summary["success_rate"] >= 0.9
