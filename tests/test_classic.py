"""A3C and A3C+ICM on the small envs (CartPole, MountainCar): the thesis's equations where the code
could drift from them, the env families, and a learning test that fails when the algorithm breaks."""

from __future__ import annotations

import csv
import json

import pytest
import torch

from algorithms import a3c, hogwild, icm
from conftest import cli
from harness import registry
from harness.envs import FAMILIES, classic
from harness.resolve import resolve
from harness.spec import RunSpec

LEARN_STEPS = 30_000  # the learning test's budget: about 2 min of a core (return ~20 at 12,000 steps, 500 here)
LEARN_RETURN = 150.0  # far above random's ~20 (a broken advantage sign or optimiser stays near it)


@pytest.mark.parametrize(("env", "shape"), [("mountain-car", (2,)), ("mario-1-1", (4, 84, 84))])
@pytest.mark.parametrize("detach", [False, True])
def test_the_forward_loss_alone_trains_the_encoder_unless_detached(env, shape, detach):
    # beta = 1: the inverse loss has no weight, so any gradient on the encoder comes from L_F (eq. 22).
    torch.manual_seed(0)
    curiosity = icm.make(icm.ICMConfig(beta=1.0, forward_detach=detach), "none", env)
    loss, _ = curiosity.segment(torch.rand(6, *shape), torch.tensor([0, 1, 2, 1, 0])).loss(torch.zeros(()))
    loss.backward()
    grads = [p.grad for p in curiosity.module.encoder.parameters()]
    norm = sum(float(g.norm()) for g in grads if g is not None)
    assert (norm == 0.0) if detach else (norm > 0.0)


def test_the_curiosity_losses_weigh_ten_to_one_per_sample_against_the_policy():
    # Eq. 22 / lambda with sums over the segment: per sample, A3C's loss 1 and the ICM's 1 / lambda = 10.
    config = icm.ICMConfig(beta=0.2)
    curiosity = icm.make(config, "sparse", "cartpole")
    total, stats = curiosity.segment(torch.rand(9, 4), torch.tensor([0, 1] * 4)).loss(torch.tensor(3.0))
    per_sample = (1 - config.beta) * stats["loss_inverse"] + config.beta * stats["loss_forward"]
    assert total.item() == pytest.approx(3.0 + 8 * per_sample / config.policy_weight, rel=1e-5)
    assert curiosity.clip_apart() and not icm.make(icm.ICMConfig(joint_clip=True), "sparse", "cartpole").clip_apart()


def test_gradients_are_clipped_apart_or_jointly():
    policy, bonus = torch.nn.Linear(1, 1, bias=False), torch.nn.Linear(1, 1, bias=False)
    for module, g in ((policy, 1.0), (bonus, 100.0)):
        module.weight.grad = torch.full((1, 1), g)
    hogwild.clip_gradients([policy, bonus], apart=True, max_norm=40.0)
    assert float(policy.weight.grad) == pytest.approx(1.0) and float(bonus.weight.grad) == pytest.approx(40.0)
    policy.weight.grad, bonus.weight.grad = torch.full((1, 1), 1.0), torch.full((1, 1), 100.0)
    hogwild.clip_gradients([policy, bonus], apart=False, max_norm=40.0)
    assert float(policy.weight.grad) == pytest.approx(40.0 / 100.005, rel=1e-4)


def test_a_truncated_segment_bootstraps_from_the_value_head_a_terminated_one_from_zero():
    env = classic.make_env("mountain-car", "sparse")  # random actions never reach the flag in 200 steps
    obs, _ = env.reset(seed=0)
    model = a3c.ActorCritic((2,), 3)
    x, state, steps = torch.as_tensor(obs).unsqueeze(0), model.initial_state(), 0
    terminated = truncated = False
    while not (terminated or truncated):
        with torch.no_grad():
            _, _, state = model(x, state)
        obs, reward, terminated, truncated, info = env.step(steps % 3)
        x, steps = torch.as_tensor(obs).unsqueeze(0), steps + 1
    assert truncated and not terminated and steps == 200 and reward == 0.0 and not info["success"]
    with torch.no_grad():
        value = float(model(x, state)[1])
    assert hogwild.bootstrap(model, x, state, terminated=False) == value != 0.0
    assert hogwild.bootstrap(model, x, state, terminated=True) == 0.0


def test_the_small_envs_have_their_own_defaults_and_mario_keeps_its_own():
    reg = registry.load()
    on = {env: resolve(RunSpec("a3c", env, FAMILIES[env].rewards[0], 0), reg)[0].config for env in ("cartpole", "mario-1-1")}
    assert {k: on["cartpole"][k] for k in a3c.CLASSIC} == a3c.CLASSIC
    assert {k: on["mario-1-1"][k] for k in a3c.CLASSIC} == {k: getattr(a3c.A3CConfig(), k) for k in a3c.CLASSIC}
    assert on["mario-1-1"]["lr"] == 1e-4 and on["mario-1-1"]["n_steps"] == 50
    given = resolve(RunSpec("a3c-icm", "cartpole", "dense", 0, config={"lr": 5e-4}), reg)[0].config
    assert given["lr"] == 5e-4 and given["gamma"] == a3c.CLASSIC["gamma"]


def _summary(tmp, *args: str) -> dict:
    r = cli("run", *args, "--results", str(tmp))
    assert r.returncode == 0, r.stderr
    (run,) = (tmp / "runs").iterdir()
    return json.loads((run / "summary.json").read_text())


def test_random_on_the_small_envs(tmp_path):
    cart = _summary(tmp_path / "c", "random", "--env", "cartpole", "--episodes", "30")
    assert 10 < cart["return_mean"] < 40 and cart["progress_mean"] == pytest.approx(cart["return_mean"] / 500)
    car = _summary(tmp_path / "m", "random", "--env", "mountain-car", "--reward", "sparse", "--episodes", "5")
    assert car["success_rate"] == 0.0 and car["return_mean"] == 0.0 and car["env_steps"] == 5 * 200


def test_a3c_icm_runs_on_mountain_car_with_curiosity_alone(tmp_path):
    s = _summary(tmp_path, "a3c-icm", "--env", "mountain-car", "--reward", "none", "--steps", "400", "--eval-episodes", "1",
                 "--set", "workers=1")  # fmt: skip
    assert s["env_steps"] == 400 and s["success_rate"] in (0.0, 1.0) and s["return_int"] > 0


@pytest.mark.slow
def test_a3c_learns_cartpole(tmp_path):
    """One worker, fixed seed: deterministic. Flipping the advantage's sign or giving the worker an Adam
    of its own (updating its local copy, not the shared weights) leaves the return near random's."""
    s = _summary(tmp_path, "a3c", "--env", "cartpole", "--seed", "1", "--steps", str(LEARN_STEPS), "--eval-every", str(LEARN_STEPS),
                 "--eval-episodes", "10", "--set", "workers=1")  # fmt: skip
    assert s["return_mean"] >= LEARN_RETURN, s


def test_frozen_lake_is_the_shortest_path_only(tmp_path):
    """The curiosity control's env: 22 steps, one-hot cells, +1 only at the goal; random all but never gets there."""
    env = classic.make_env("frozen-lake", "sparse")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (144,) and obs[0] == 1.0 and obs.sum() == 1.0
    total, steps = 0.0, 0
    for action in [2, 1] * 11:  # right, down, ... : a shortest path
        obs, reward, terminated, truncated, info = env.step(action)
        total, steps = total + float(reward), steps + 1
    assert (total, terminated, info["success"], steps, int(obs.argmax())) == (1.0, True, True, 22, 143)
    env.reset(seed=0)
    for _ in range(22):  # one wasted move (up, into the wall) and the goal is out of reach
        obs, reward, terminated, truncated, info = env.step(3 if _ == 0 else 2)
    assert truncated and not info["success"] and reward == 0.0
    none = classic.make_env("frozen-lake", "none")
    none.reset(seed=0)
    assert sum(float(none.step(a)[1]) for a in [2, 1] * 11) == 0.0  # `none`: no reward, even at the goal
    rand = _summary(tmp_path, "random", "--env", "frozen-lake", "--episodes", "50")
    assert rand["success_rate"] == 0.0 and rand["env_steps"] == 50 * 22


def test_a3c_icm_on_frozen_lake_is_deterministic_with_one_worker(tmp_path):
    args = ("a3c-icm", "--env", "frozen-lake", "--seed", "3", "--steps", "1000", "--eval-every", "500", "--eval-episodes", "2",
            "--set", "workers=1")  # fmt: skip
    a, b = _summary(tmp_path / "a", *args), _summary(tmp_path / "b", *args)
    rows = [
        [
            {k: v for k, v in r.items() if k != "wall_s"}
            for r in csv.DictReader(open(next((tmp_path / d / "runs").iterdir()) / "metrics.csv"))
        ]
        for d in "ab"
    ]
    assert rows[0] == rows[1] and len(rows[0]) == 3 and a["success_rate"] == b["success_rate"]
    spec = json.loads((next((tmp_path / "a" / "runs").iterdir()) / "spec.json").read_text())
    config = spec["spec"]["config"]
    assert config["eta"] == 0.05 and config["lr"] == a3c.CLASSIC["lr"]  # the control's eta, A3C's small-env defaults
    assert config["entropy_coef"] == 0.0  # and, as the control's PPO, no entropy bonus
