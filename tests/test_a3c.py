"""A3C and A3C+ICM: the shared optimiser, the losses, curiosity, and real runs on the emulator."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from algorithms import a3c, hogwild, hogwild_rows, hogwild_state, icm
from conftest import CLOCK, children, cli
from harness.envs import mario

NO_CUDA = pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
SMALL = ["--eval-every", "200", "--eval-episodes", "1", "--set", "n_steps=20", "--set", "stall_steps=40"]


def _step_once(model: torch.nn.Module, optimizer: hogwild.SharedAdam) -> None:
    """A child's Hogwild update: its own gradient, the shared optimiser's step."""
    torch.set_num_threads(1)
    loss = sum(p.sum() for p in model.parameters())
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()


def test_shared_adam_state_is_shared_across_processes():
    model = torch.nn.Linear(3, 2).share_memory()
    optimizer = hogwild.SharedAdam(model.parameters(), lr=0.1)
    before = [p.detach().clone() for p in model.parameters()]
    ctx = mp.get_context("spawn")
    for _ in range(2):
        child = ctx.Process(target=_step_once, args=(model, optimizer))
        child.start()
        child.join(timeout=120)
        assert child.exitcode == 0
    for p, p0 in zip(model.parameters(), before, strict=True):
        state = optimizer.state[p]
        assert state["step"].item() == 2.0  # both children's steps counted in the parent's state
        assert torch.all(state["exp_avg"] != 0) and torch.all(state["exp_avg_sq"] != 0)
        torch.testing.assert_close(p.detach(), p0 - 0.2)  # two Adam steps of lr on a constant gradient


def test_a_checkpoint_restores_weights_and_adam_state_into_the_shared_tensors():
    model = torch.nn.Linear(3, 2).share_memory()
    optimizer = hogwild.SharedAdam(model.parameters(), lr=0.1)
    _step_once(model, optimizer)
    saved = hogwild_state.weights(hogwild_state.snapshot(model, None, optimizer))
    fresh = torch.nn.Linear(3, 2).share_memory()
    fresh_opt = hogwild.SharedAdam(fresh.parameters(), lr=0.1)
    shared = [fresh_opt.state[p]["exp_avg"].data_ptr() for p in fresh.parameters()]
    hogwild_state.restore(fresh, None, fresh_opt, saved)
    for p, q in zip(model.parameters(), fresh.parameters(), strict=True):
        torch.testing.assert_close(q.detach(), p.detach())
        for key in ("step", "exp_avg", "exp_avg_sq"):
            torch.testing.assert_close(fresh_opt.state[q][key], optimizer.state[p][key])
        assert q.is_shared() and fresh_opt.state[q]["exp_avg"].is_shared()
    assert [fresh_opt.state[p]["exp_avg"].data_ptr() for p in fresh.parameters()] == shared  # copied in place


def test_advantages_with_lambda_one_are_n_step_returns_minus_values():
    rewards, values = torch.tensor([1.0, 0.0, 2.0]), torch.tensor([0.5, 0.4, 0.3])
    adv = hogwild.advantages(rewards, values, bootstrap=1.0, gamma=0.9, lam=1.0)
    returns = torch.tensor([1 + 0.9 * (0 + 0.9 * (2 + 0.9)), 0 + 0.9 * (2 + 0.9), 2 + 0.9])
    torch.testing.assert_close(adv, returns - values)
    one_step = hogwild.advantages(rewards, values, bootstrap=1.0, gamma=0.9, lam=0.0)
    torch.testing.assert_close(one_step, rewards + 0.9 * torch.tensor([0.4, 0.3, 1.0]) - values)


Row = tuple[int, int, object, dict[str, float]]


def curve(messages: list[tuple[str, int, int, object]], workers: int = 2, budget: int = 100) -> list[Row]:
    """The rows `hogwild.collect` makes of workers' messages arriving in the given order."""
    stream = iter(messages)
    return list(hogwild_rows.collect(lambda: next(stream), set(), workers, budget, a3c.Problem("dense", a3c.A3CConfig())))


def episode(progress: float) -> dict[str, float]:
    return {"progress": progress, "ret": 0.0}


def test_the_last_row_waits_for_every_worker_past_the_budget():
    # Worker 0 passes the budget at 100, worker 1 ends the segment it had started at 130; worker
    # 1's episode reaches the queue before worker 0's snapshot. Each row gets what was counted up
    # to its step, the last row everything else, and it is the newest snapshot.
    rows = curve(
        [
            ("episode", 0, 100, episode(0.1)),
            ("episode", 1, 130, episode(0.3)),
            ("snapshot", 0, 100, "w100"),
            ("exit", 0, 0, None),
            ("snapshot", 1, 130, "w130"),
            ("exit", 1, 0, None),
        ]
    )
    assert [(step, n, w) for step, n, w, _ in rows] == [(130, 2, "w130")]
    assert rows[0][3]["train_progress_mean"] == pytest.approx(0.2)


def test_rows_take_episodes_by_the_step_they_were_counted_at():
    # Worker 1's episode counted at 60 arrives before the row at 50 and belongs to the next one;
    # worker 0's counted at 40 arrives after the row at 50 and goes into the next row.
    rows = curve(
        [
            ("update", 1, 60, {"loss": 2.0}),
            ("episode", 1, 60, episode(0.6)),
            ("update", 0, 50, {"loss": 1.0}),
            ("snapshot", 0, 50, "w50"),
            ("episode", 0, 40, episode(0.4)),
            ("exit", 1, 0, None),
            ("snapshot", 0, 100, "w100"),
            ("exit", 0, 0, None),
        ],
        budget=100,
    )
    assert [(step, n, w) for step, n, w, _ in rows] == [(50, 0, "w50"), (100, 2, "w100")]
    assert rows[0][3] == {"loss": 1.0}
    assert rows[1][3]["loss"] == 2.0 and rows[1][3]["train_progress_mean"] == pytest.approx(0.5)


def test_a_worker_error_stops_the_curve_with_its_last_line():
    with pytest.raises(RuntimeError, match="A3C worker 1 failed: ValueError: bad"):
        curve([("error", 1, 0, "Traceback ...\nValueError: bad\n")])


def test_intrinsic_reward_falls_on_a_transition_it_has_been_trained_on():
    env = mario.make_env("none")
    obs, _ = env.reset(seed=0)
    nxt, *_ = env.step(1)
    env.close()
    frames, a = torch.cat((a3c.frames(obs), a3c.frames(nxt))), torch.tensor([1])
    torch.manual_seed(0)
    curiosity = icm.make(icm.ICMConfig(), "none")
    opt = torch.optim.Adam(curiosity.module.parameters(), lr=1e-3)
    first = curiosity.segment(frames, a).rewards.item()
    policy_loss = torch.zeros(())
    for _ in range(60):  # the inverse model first grows the features, then the forward model catches up
        loss, stats = curiosity.segment(frames, a).loss(policy_loss)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert first > 0 and curiosity.segment(frames, a).rewards.item() < 0.2 * first
    assert stats["loss_inverse"] < math.log(mario.N_ACTIONS)  # it also learned which action it was


@pytest.mark.parametrize("detach", [False, True])
def test_one_encoding_of_a_segment_gives_the_rewards_and_gradients_of_its_transitions_encoded_apart(detach):
    # The definition (eqs. 19-21) per transition (s_t, a_t, s_t+1), each state encoded on its own.
    torch.manual_seed(0)
    curiosity = icm.make(icm.ICMConfig(forward_detach=detach), "dense")
    module, frames, acts = curiosity.module, torch.rand(6, 4, 84, 84), torch.tensor([0, 3, 1, 6, 2])
    phi, phi_next = module.encoder(frames[:-1]), module.encoder(frames[1:])
    logits = module.inverse(torch.cat([phi, phi_next], 1))
    onehot = torch.nn.functional.one_hot(acts, module.n_actions).float()
    predicted = module.forward_model(torch.cat([phi.detach() if detach else phi, onehot], 1))
    target = phi_next.detach() if detach else phi_next
    rewards = curiosity.config.eta / 2 * (predicted - target).pow(2).sum(1)
    inverse = torch.nn.functional.cross_entropy(logits, acts, reduction="sum")
    beta, lam = curiosity.config.beta, curiosity.config.policy_weight
    ((1 - beta) * inverse + beta * 0.5 * (predicted - target).pow(2).sum()).div(lam).backward()
    apart = [p.grad.clone() for p in module.parameters()]
    module.zero_grad()
    segment = curiosity.segment(frames, acts)
    segment.loss(torch.zeros(()))[0].backward()
    assert torch.allclose(segment.rewards, rewards.detach(), rtol=1e-5, atol=1e-9)
    for once, definition in zip((p.grad for p in module.parameters()), apart, strict=True):
        assert (once - definition).norm() <= 1e-5 * definition.norm()  # float32 sums in another order


def test_curiosity_replaces_the_reward_only_under_none():
    assert icm.make(icm.ICMConfig(), "none").replace_extrinsic()
    assert not icm.make(icm.ICMConfig(), "sparse").replace_extrinsic()


def _run(tmp: Path, algorithm: str, reward: str, *extra: str) -> tuple[dict, list[dict]]:
    args = ("--env", "mario-1-1", "--reward", reward, "--seed", "0", "--steps", "200", *SMALL, *extra, "--results", str(tmp))
    r = cli("run", algorithm, *args)
    assert r.returncode == 0, r.stderr
    (run,) = (tmp / "runs").iterdir()
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    return json.loads((run / "summary.json").read_text()), rows


def _finite(rows: list[dict], keys: tuple[str, ...]) -> None:
    """Every logged value finite. With several workers an evaluation row may follow the previous one
    with no update in between: its loss columns are empty, not zero."""
    trained = [row for row in rows if row["env_step"] != "0"]
    assert trained
    for key in keys:
        values = [row[key] for row in trained if row[key] != ""]
        assert values, f"no {key} logged"
        assert all(math.isfinite(float(v)) for v in values), (key, values)


@pytest.fixture(scope="module")
def a3c_runs(tmp_path_factory) -> list[tuple[dict, list[dict]]]:
    """The same one-worker spec twice, in two stores."""
    return [_run(tmp_path_factory.mktemp(f"a3c{i}"), "a3c", "dense", "--set", "workers=1") for i in range(2)]


def test_a3c_trains_on_the_emulator_with_finite_losses(a3c_runs):
    summary, rows = a3c_runs[0]
    assert summary["env_steps"] == 200 and 0 <= summary["progress_mean"] <= summary["progress_max"] <= 1
    assert [row["env_step"] for row in rows][0] == "0" and rows[-1]["env_step"] == "200"
    _finite(rows, ("loss_policy", "loss_value", "entropy", "progress_mean", "return_ext"))


def test_one_worker_a3c_is_deterministic(a3c_runs):
    (s1, rows1), (s2, rows2) = a3c_runs
    assert {k: v for k, v in s1.items() if k not in CLOCK} == {k: v for k, v in s2.items() if k not in CLOCK}
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in rows1] == [{k: v for k, v in r.items() if k != "wall_s"} for r in rows2]


@pytest.mark.slow
def test_a3c_icm_with_two_workers_and_no_extrinsic_reward(tmp_path):
    summary, rows = _run(tmp_path, "a3c-icm", "none", "--set", "workers=2")
    assert summary["env_steps"] >= 200
    _finite(rows, ("loss_policy", "loss_inverse", "loss_forward", "return_int"))
    assert all(float(row["return_ext"]) == 0.0 for row in rows)
    assert float(rows[0]["return_int"]) > 0


@pytest.mark.slow
@pytest.mark.parametrize(("fault", "message"), [("raise", "injected emulator fault"), ("kill", "killed by signal 9")])
def test_a_dying_worker_fails_the_run_with_its_error(tmp_path, fault, message):
    r = cli(
        "run", "a3c-faulty", "--env", "mario-1-1", "--steps", "100000", "--set", f"fault={fault}", "--set", "stall_steps=20",
        "--set", "fault_after=20", "--results", str(tmp_path), plugins=True,
    )  # fmt: skip
    assert r.returncode == 1, r.stderr
    assert "A3C worker 1" in r.stdout and message in r.stdout and "Traceback" not in r.stdout + r.stderr
    (run,) = (tmp_path / "runs").iterdir()
    failed = json.loads((run / "failed.json").read_text())
    assert message in failed["error"]
    if fault == "raise":  # the worker's own traceback is kept
        assert "in step" in failed["traceback"] and "injected emulator fault" in failed["traceback"]
    assert not (run / "summary.json").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["a3c", "--reward", "dense", "--set", "workers=0"], "workers of a3c must lie in 1..64"),
        (["a3c", "--reward", "dense", "--set", "frame_skip=0"], "frame_skip must be at least 1"),
        (["a3c-icm", "--reward", "dense", "--set", "frame_stack=0"], "frame_stack must be at least 1"),
        (["a3c", "--reward", "very-sparse"], "very-sparse"),
        (["a3c", "--reward", "dense", "--episodes", "3"], "steps"),
        pytest.param(["a3c", "--reward", "dense", "--device", "cuda"], "no CUDA device", marks=NO_CUDA),
    ],
)
def test_bad_a3c_input_is_one_sentence_exit_2(tmp_path, args, message):
    r = cli("run", args[0], "--env", "mario-1-1", *args[1:], "--results", str(tmp_path))
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "runs").exists()


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc")
def test_workers_end_when_the_run_is_killed(tmp_path):
    """SIGKILL the run's process: its Hogwild workers must not train on unowned."""
    args = ["run", "a3c", "--env", "mario-1-1", "--reward", "dense", "--steps", "1000000", "--set", "workers=2", "--results", str(tmp_path)]
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while len(workers := [c for c in children(proc.pid) if _is_spawned(c)]) < 2:
            assert time.monotonic() < deadline, "the workers never started"
            time.sleep(0.5)
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 30
    while any(_alive(w) for w in workers):
        assert time.monotonic() < deadline, "a worker outlived its run"
        time.sleep(0.25)


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _is_spawned(pid: int) -> bool:
    cmd = _cmdline(pid)
    return "spawn_main" in cmd and "resource_tracker" not in cmd
