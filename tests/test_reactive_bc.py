"""The five behaviour-cloning plugins on the real FetchPickAndPlace (a few real episodes each)."""

import csv
import json

import numpy as np
import pytest
import torch

from algorithms.bc_policy import BEHAVIOURS, E2E, LearnedController, ReactiveNet, label
from algorithms.reactive_bc import SCHEDULES, head_sizes
from conftest import cli, tree_digest, without_clock
from harness import registry, runner
from harness.envs import fetch
from harness.plugin import eval_seed
from harness.resolve import resolve
from harness.spec import RunSpec
from harness.store import Store

ALGOS = list(SCHEDULES)
FAST = {"approach_episodes": 6, "manipulate_episodes": 3, "retract_episodes": 3}


def run(tmp_path, algorithm, episodes=12, **config):
    if algorithm != "bc-e2e":
        config = {**FAST, **config}
    spec, _ = resolve(
        RunSpec(algorithm, "fetch-pick-place", "sparse", seed=0, episodes=episodes, eval_every=6, eval_episodes=2, config=config),
        registry.load(),
    )
    out = runner.execute(spec, str(tmp_path))
    assert out.status == "done", out.error
    return out, Store(tmp_path).run_dir(out.run_id)


def metrics(folder):
    return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader((folder / "metrics.csv").open())]


def on_policy_error(net, heads, episodes=3):
    """Mean squared distance to the expert's label over the steps the learned heads act, on the
    run's evaluation seeds, with the learned controller driving: the quantity online imitation lowers."""
    env = fetch.make_env("sparse")
    controller, errors = LearnedController(net, heads), []
    for i in range(episodes):
        obs, _ = env.reset(seed=eval_seed(0, i))
        controller.reset(obs)
        for _ in range(fetch.EPISODE_STEPS):
            phase = controller.tracker.update(obs)
            head = E2E if E2E in heads else next((h for h in heads if BEHAVIOURS[h] == phase), None)
            if head is not None:
                with torch.no_grad():
                    out = net(torch.from_numpy(fetch.policy_input(obs)), head).numpy()
                errors.append(np.mean((out - label(head, phase, obs)) ** 2))
            obs, *_ = env.step(controller.action(phase, obs))
    env.close()
    return float(np.mean(errors))


@pytest.mark.parametrize("algorithm", ALGOS)
def test_plugin_learns_on_real_episodes(tmp_path, algorithm):
    config = {"lr": 1e-3} if algorithm == "bc-e2e" else {"lr": 1e-3, "stop_after": "approach", "approach_episodes": 80}
    out, folder = run(tmp_path, algorithm, episodes=80, **config)
    schedule = SCHEDULES[algorithm]
    torch.manual_seed(0)  # the run's own initialisation, untrained
    untrained = ReactiveNet(head_sizes(schedule))
    trained = ReactiveNet(head_sizes(schedule))
    trained.load_state_dict(torch.load(folder / "checkpoint.pt", weights_only=True)["model"])
    before, after = on_policy_error(untrained, schedule.acting(0)), on_policy_error(trained, schedule.acting(0))
    assert after < 0.2 * before, (before, after)
    rows = metrics(folder)
    assert rows[0]["episode"] == "0" and rows[-1]["stage"] == "final"
    assert out.summary["episodes"] == 80 and out.summary["env_steps"] == 80 * 50


def test_every_stage_boundary_and_the_final_controller_are_evaluated(tmp_path):
    out, folder = run(tmp_path, "bc-separate", episodes=12)
    stages = [r["stage"] for r in metrics(folder)]
    assert stages == ["approach", "approach", "manipulate", "retract", "final"]
    assert out.summary["stages_done"] == "approach,manipulate,retract"
    assert (out.summary["approach_episodes"], out.summary["manipulate_episodes"], out.summary["retract_episodes"]) == (6, 3, 3)
    assert sorted(p.name for p in folder.glob("*.pt")) == ["checkpoint.pt", "stage-approach.pt", "stage-manipulate.pt", "stage-retract.pt"]


def test_total_budget_caps_the_stages(tmp_path):
    out, _ = run(tmp_path, "bc-sequential", episodes=8)
    assert out.summary["episodes"] == 8
    assert (out.summary["approach_episodes"], out.summary["manipulate_episodes"]) == (6, 2)
    assert out.summary["stages_done"] == "approach,manipulate"


# The separate schedules: their scripted approach reaches the later phases even when the learned
# approach is still poor, so the later stages really train in a short test.
@pytest.mark.parametrize("algorithm, frozen", [("bc-separate-freeze", True), ("bc-separate", False)])
def test_freeze_stops_the_feature_extractor_after_approach(tmp_path, algorithm, frozen):
    _, folder = run(tmp_path, algorithm, lr=1e-3)
    after_approach = torch.load(folder / "stage-approach.pt", weights_only=True)["model"]
    final = torch.load(folder / "checkpoint.pt", weights_only=True)["model"]
    same = all(torch.equal(after_approach[k], final[k]) for k in final if k.startswith("features."))
    assert same is frozen
    assert not torch.equal(after_approach["heads.manipulate.weight"], final["heads.manipulate.weight"])


def test_schedules_say_who_acts():
    seq, sep, e2e = SCHEDULES["bc-sequential"], SCHEDULES["bc-separate"], SCHEDULES["bc-e2e"]
    assert [seq.acting(i) for i in range(3)] == [("approach",), ("approach", "manipulate"), ("approach", "manipulate", "retract")]
    assert [sep.acting(i) for i in range(3)] == [("approach",), ("manipulate",), ("retract",)]
    assert e2e.acting(0) == (E2E,)
    assert SCHEDULES["bc-separate-freeze"].freeze_after == "approach" and SCHEDULES["bc-separate"].freeze_after is None


def test_same_spec_and_seed_give_identical_numbers(tmp_path):
    a, fa = run(tmp_path / "a", "bc-sequential-freeze", lr=1e-3)
    b, fb = run(tmp_path / "b", "bc-sequential-freeze", lr=1e-3)
    assert a.run_id == b.run_id
    assert metrics(fa) == metrics(fb)
    assert without_clock(a.summary) == without_clock(b.summary)


def test_later_stages_rerun_from_a_stage_checkpoint_match_the_whole_run(tmp_path):
    _, whole = run(tmp_path / "whole", "bc-sequential", lr=1e-3)
    _, part = run(tmp_path / "part", "bc-sequential", lr=1e-3, stop_after="approach")
    out, rest = run(tmp_path / "rest", "bc-sequential", lr=1e-3, init_from=str(part / "stage-approach.pt"))
    assert metrics(rest) == metrics(whole)[2:]  # whole: untrained point, approach end, then the rest
    a = torch.load(whole / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(rest / "checkpoint.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_eval_only_evaluates_a_finished_model_again(tmp_path):
    done, folder = run(tmp_path, "bc-separate-freeze", lr=1e-3)
    again, _ = run(tmp_path, "bc-separate-freeze", lr=1e-3, init_from=str(folder / "checkpoint.pt"), eval_only=True)
    assert again.run_id != done.run_id
    assert again.summary["success_rate"] == done.summary["success_rate"]
    assert again.summary["episodes"] == done.summary["episodes"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A results store with one finished bc-separate-freeze run, and its checkpoint path."""
    root = tmp_path_factory.mktemp("store")
    _, folder = run(root, "bc-separate-freeze")
    return root, folder / "checkpoint.pt"


def bad_input(finished, *sets, algorithm="bc-separate-freeze"):
    root, _ = finished
    before = tree_digest(root)
    out = cli(
        "run", algorithm, "--env", "fetch-pick-place", "--episodes", "4", "--results", str(root), *[a for s in sets for a in ("--set", s)]
    )
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr and out.stderr.count("\n") == 1
    assert tree_digest(root) == before
    return out.stderr


def test_unknown_stage_name(finished):
    assert "unknown stage 'grasp' for bc-separate-freeze; its stages: approach, manipulate, retract" in bad_input(
        finished, "stop_after=grasp"
    )


def test_freeze_flag_on_e2e(finished):
    assert "unknown config key 'freeze' for bc-e2e" in bad_input(finished, "freeze=true", algorithm="bc-e2e")


def test_checkpoint_from_another_algorithm(finished):
    _, ckpt = finished
    assert "is from bc-separate-freeze, not bc-separate" in bad_input(finished, f"init_from={ckpt}", algorithm="bc-separate")
    assert "is from bc-separate-freeze, not bc-e2e" in bad_input(finished, f"init_from={ckpt}", algorithm="bc-e2e")


def test_checkpoint_of_another_shape(finished):
    _, ckpt = finished
    assert "another network shape" in bad_input(finished, f"init_from={ckpt}", "hidden=64")


def test_missing_or_corrupt_checkpoint(finished, tmp_path):
    assert "does not exist" in bad_input(finished, f"init_from={tmp_path / 'none.pt'}")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    assert "cannot be read" in bad_input(finished, f"init_from={junk}")
    assert "eval_only needs init_from" in bad_input(finished, "eval_only=true")


def test_checkpoints_hold_plain_values_and_tensors_only(finished):
    _, ckpt = finished
    data = torch.load(ckpt, weights_only=True)  # raises on anything but tensors and plain values
    assert data["algorithm"] == "bc-separate-freeze" and data["stages_done"] == ["approach", "manipulate", "retract"]
    # every metrics row but the final evaluation, which comes after the last checkpoint
    assert data["progress"]["episodes"] == data["episodes"] and data["resume_meta"]["metrics_rows"] == 4
    stage = torch.load(ckpt.parent / "stage-approach.pt", weights_only=True)
    assert json.dumps({k: v for k, v in stage.items() if k != "model"})


@pytest.mark.parametrize(
    ("width", "batch", "frozen", "phase_input"),
    [(4, 0, False, False), (3, 0, True, False), (4, 64, False, True), (3, 7, True, True)],
)
def test_the_hand_written_update_is_autograds_and_adams_bit_for_bit(width, batch, frozen, phase_input):
    """bc_update.update against loss.backward() + Adam(fused=True).step() on a copy of the same net:
    the same outputs, losses, weights and optimizer state after every one of 40 steps, one sample or a
    minibatch, features trained or frozen (only the head in the optimizer)."""
    import copy

    from algorithms import bc_update

    torch.manual_seed(0)
    nets = [ReactiveNet({"h": width}, phase_input=phase_input)]
    nets.append(copy.deepcopy(nets[0]))
    opts = [
        torch.optim.Adam(list(n.heads["h"].parameters()) + ([] if frozen else list(n.features.parameters())), lr=1e-3, fused=True)
        for n in nets
    ]
    rng = np.random.default_rng(0)
    for _ in range(40):
        shape = (batch, nets[0].in_dim) if batch else (nets[0].in_dim,)
        x = torch.from_numpy(rng.normal(size=shape).astype(np.float32))
        y = torch.from_numpy(rng.uniform(-1, 1, size=shape[:-1] + (width,)).astype(np.float32))
        out = nets[0](x, "h")
        loss = torch.nn.functional.mse_loss(out, y)
        opts[0].zero_grad(set_to_none=True)
        loss.backward()
        opts[0].step()
        mine, my_loss = bc_update.update(nets[1], "h", x, y, opts[1])
        assert torch.equal(out.detach(), mine) and loss.item() == my_loss
    for a, b in zip(nets[0].parameters(), nets[1].parameters(), strict=True):
        assert torch.equal(a, b)
    for a, b in zip(opts[0].state_dict()["state"].values(), opts[1].state_dict()["state"].values(), strict=True):
        assert all(torch.equal(a[k], b[k]) for k in ("step", "exp_avg", "exp_avg_sq"))
