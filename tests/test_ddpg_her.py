"""ddpg-her on the real FetchPickAndPlace, a few episodes: it runs, learns from both rewards, checkpoints,
resumes bit for bit, and gives the same numbers for the same seed."""

import csv

import numpy as np
import pytest
import torch

from harness import registry, runner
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
    ckpt = checkpoint(root, out.run_id)
    assert ckpt["progress"]["episodes"] == 6 and ckpt["buffer"]["full"] and len(ckpt["buffer"]["actions"]) == 300  # sized to the budget
    assert set(np.unique(ckpt["buffer"]["rewards"].numpy())) <= {-1.0, 0.0}  # sparse


def test_same_seed_same_numbers(whole, tmp_path):
    root, out = whole
    again = runner.execute(spec(), str(tmp_path))
    assert again.run_id == out.run_id and rows(tmp_path, again.run_id) == rows(root, out.run_id)
    a, b = checkpoint(root, out.run_id)["policy"], checkpoint(tmp_path, again.run_id)["policy"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_stopped_run_resumes_bit_for_bit(whole, tmp_path, monkeypatch):
    root, out = whole

    def stop_at_4(self, done):
        if done == 4:
            raise KeyboardInterrupt  # as Ctrl-C would, after the checkpoint at episode 3, between two episodes of a round

    monkeypatch.setattr(RunContext, "tick", stop_at_4)
    with pytest.raises(KeyboardInterrupt):
        runner.execute(spec(), str(tmp_path))
    assert checkpoint(tmp_path, out.run_id)["progress"]["episodes"] == 3
    monkeypatch.undo()
    resumed = runner.execute(spec(), str(tmp_path))
    assert resumed.status == "done" and any("resumed from its checkpoint" in n for n in resumed.notes)
    assert rows(tmp_path, out.run_id) == rows(root, out.run_id)
    a, b = checkpoint(root, out.run_id), checkpoint(tmp_path, out.run_id)
    assert all(torch.equal(a["policy"][k], b["policy"][k]) for k in a["policy"])
    assert all(torch.equal(a["buffer"][k], b["buffer"][k]) for k in a["buffer"] if isinstance(a["buffer"][k], torch.Tensor))


def test_dense_reward_is_the_envs_and_relabelled_with_it(tmp_path):
    out = runner.execute(spec("dense", episodes=2, normalise=False), str(tmp_path))
    assert out.status == "done", out.error
    rewards = checkpoint(tmp_path, out.run_id)["buffer"]["rewards"].numpy()
    assert (rewards <= 0).all() and not set(np.unique(rewards)) <= {-1.0, 0.0}  # minus the block's distance to the goal


@pytest.mark.parametrize(
    "config, message",
    [
        ({"gamma": 1.5}, "gamma and tau in (0, 1]"),
        ({"batch_size": 0}, "batch_size, hidden, layers and train_every must be positive"),
        ({"buffer_size": 10}, "buffer_size must hold one episode"),
        ({"buffer_size": 2_000_000}, "and at most 1000000"),
        ({"noise_std": -0.1}, "must be at least 0"),
        ({"goal_selection": "past"}, "goal_selection is one of future, final, episode"),
    ],
)
def test_bad_config_is_one_sentence(config, message):
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)").replace("]", r"\]")):
        spec(**config)
