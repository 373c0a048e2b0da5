"""Recordings read back: `rerun rrd verify`, then the recording's own data through rerun's Python
API (`rerun.chunk.RrdReader`; rerun 0.41 has no `rerun.dataframe`), checked against metrics.csv."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import torch
from test_faults import kill_when, metrics_rows, popen

from conftest import cli, tree_digest
from harness import registry, runner
from harness.envs import fetch
from harness.plugin import eval_seed
from harness.resolve import resolve
from harness.spec import RunSpec, load_experiment, run_id
from harness.store import Store
from harness.telemetry import Recording, RecordOptions, recording_files

RERUN = str(Path(sys.executable).parent / "rerun")
REPO = Path(__file__).resolve().parents[1]
FAST = {"approach_episodes": 6, "manipulate_episodes": 3, "retract_episodes": 3}
BEHAVIOURS = {"approach", "manipulate", "retract", "hold"}


def verify(path: Path, footer: bool = True) -> subprocess.CompletedProcess:
    args = [RERUN, "rrd", "verify", *([] if footer else ["--check-footers", "false"]), str(path)]
    return subprocess.run(args, capture_output=True, text=True, timeout=120)


def read(*paths: Path) -> dict[str, list[dict]]:
    """Every row of every entity in the recording files: timeline values and components."""
    from rerun.chunk import RrdReader

    rows: dict[str, list[dict]] = defaultdict(list)
    for path in paths:
        for chunk in RrdReader(path).stream():
            batch = chunk.to_record_batch().to_pydict()
            batch.pop("rerun.controls.RowId", None)
            for i in range(chunk.num_rows):
                rows[chunk.entity_path].append({k: v[i] for k, v in batch.items()})
    return rows


def layout(path: Path) -> tuple[dict[str, tuple[str, list[str]]], str]:
    """The recording's blueprint: view name -> (origin, content queries), and the time panel's timeline."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    (store,) = reader.blueprints()
    rows = {c.entity_path: c.to_record_batch().to_pydict() for c in reader.stream(store=store)}
    views = {}
    for entity, row in rows.items():
        if entity.startswith("/view/") and "ViewBlueprint:display_name" in row:
            queries = rows.get(f"{entity}/ViewContents", {}).get("ViewContents:query", [["$origin/**"]])[0]
            views[row["ViewBlueprint:display_name"][0][0]] = (row["ViewBlueprint:space_origin"][0][0], queries)
    return views, rows["/time_panel"]["TimePanelBlueprint:timeline"][0][0]


def check_layout(path: Path, data: dict[str, list[dict]], views: set[str]) -> None:
    """Every view the blueprint names exists, and each of its queries selects logged entities."""
    shown, timeline = layout(path)
    assert set(shown) == views and timeline == "rollout_frame"
    for name, (origin, queries) in shown.items():
        for query in queries:
            rule = query.removeprefix("+ ").replace("$origin", origin)
            if rule.startswith("- "):
                continue
            prefix = rule.removesuffix("/**")
            slot = re.match(r"/rollouts/r\d+/", prefix)
            if slot and not any(e.startswith(slot.group()) for e in data):
                continue  # a slot this run did not fill (fewer evaluation episodes than record_rollouts)
            assert any(e == prefix or e.startswith(prefix + "/") for e in data), (name, query)


def scalar(row: dict) -> float:
    (value,) = row["Scalars:scalars"]
    return value


def metrics(folder: Path, clock: bool = False) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if clock or k != "wall_s"} for r in csv.DictReader((folder / "metrics.csv").open())]


def bc_run(root: Path, algorithm: str = "bc-separate", record: RecordOptions | None = None, episodes: int = 12, **config):
    spec, _ = resolve(
        RunSpec(
            algorithm, "fetch-pick-place", "sparse", seed=0, episodes=episodes, eval_every=6, eval_episodes=3, config={**FAST, **config}
        ),
        registry.load(),
    )
    out = runner.execute(spec, str(root), record=record or RecordOptions())
    assert out.status == "done", out.error
    return out, Store(root).run_dir(out.run_id)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One short bc-separate run (5 evaluation points of 3 episodes) with the default recording."""
    out, folder = bc_run(tmp_path_factory.mktemp("store"))
    return out, folder, read(folder / "recording.rrd")


def test_recording_verifies_and_names_what_it_holds(recorded):
    _, folder, data = recorded
    assert recording_files(folder) == [folder / "recording.rrd"]
    check = verify(folder / "recording.rrd")
    assert check.returncode == 0, check.stderr
    expected = {"/world", "/world/table", "/metrics/success_rate", "/metrics/train_mse", "/metrics/wall_s", "/metrics/stage"}
    for j in range(3):
        expected |= {f"/world/r{j}/{n}" for n in ("gripper", "gripper_path", "block", "block_path", "goal")}
        expected |= {f"/rollouts/r{j}/{n}" for n in ("info", "behaviour", "action", "reward", "success", "return")}
    assert expected <= set(data), expected - set(data)
    assert not any(p.startswith("/rollouts/r3") for p in data)  # record_rollouts defaults to 3
    from rerun.chunk import RrdReader

    (entry,) = RrdReader(folder / "recording.rrd").recordings()
    assert (entry.application_id, entry.recording_id) == ("rrlbench-fetch-pick-place", folder.name)
    views = {"learning curve", "other metrics", "gripper, block and goal", "behaviour", "action (dx, dy, dz, gripper)"}
    check_layout(folder / "recording.rrd", data, views)


def test_metric_curves_match_metrics_csv(recorded):
    _, folder, data = recorded
    rows = metrics(folder, clock=True)
    curve = [(r["episode"], r["env_step"], scalar(r)) for r in data["/metrics/success_rate"]]
    assert curve == [(int(r["episode"]), int(r["env_step"]), float(r["success_rate"])) for r in rows]
    assert [scalar(r) for r in data["/metrics/wall_s"]] == [float(r["wall_s"]) for r in rows]
    assert [scalar(r) for r in data["/metrics/train_mse"]] == [float(r["train_mse"]) for r in rows if r["train_mse"]]
    assert [r["TextLog:text"][0] for r in data["/metrics/stage"]] == [f"stage: {r['stage']}" for r in rows]


def test_rollouts_are_the_evaluation_episodes(recorded):
    """Each evaluation point records its 3 episodes: their mean success is the point's success_rate."""
    _, folder, data = recorded
    rows = metrics(folder)
    by_frame = sorted((r["rollout_frame"], j, scalar(r)) for j in range(3) for r in data[f"/rollouts/r{j}/success"])
    assert len(by_frame) == 3 * len(rows)
    for k, row in enumerate(rows):
        point = by_frame[3 * k : 3 * k + 3]
        assert [j for _, j, _ in point] == [0, 1, 2]
        assert np.mean([s for _, _, s in point]) == pytest.approx(float(row["success_rate"]))
    env = fetch.make_env("sparse")
    for j in range(3):  # the goal each rollout shows is its evaluation seed's goal
        obs, _ = env.reset(seed=eval_seed(0, j))
        goals = data[f"/world/r{j}/goal"]
        assert len(goals) == len(rows) * fetch.EPISODE_STEPS
        assert np.allclose(goals[0]["Points3D:positions"][0], obs["desired_goal"], atol=1e-6)
        assert np.allclose(data[f"/world/r{j}/gripper"][0]["Points3D:positions"][0], obs["observation"][:3], atol=1e-6)
    env.close()


def test_rollout_steps_carry_behaviour_and_action(recorded):
    _, _, data = recorded
    states = data["/rollouts/r0/behaviour"]
    assert {r["StateChange:state"][0] for r in states} <= BEHAVIOURS
    assert states[0]["StateChange:state"] == ["approach"] and states[0]["rollout_step"] == 0
    per_step = [r for r in data["/rollouts/r0/action"] if "Scalars:scalars" in r]
    (names,) = [r["SeriesLines:names"] for r in data["/rollouts/r0/action"] if "SeriesLines:names" in r]
    assert names == ["dx", "dy", "dz", "gripper"]
    actions = np.array([r["Scalars:scalars"] for r in per_step])
    assert actions.shape[1] == 4 and np.all(np.abs(actions) <= 1.0)
    assert [r["rollout_step"] for r in per_step][: fetch.EPISODE_STEPS] == list(range(fetch.EPISODE_STEPS))
    frames = [r["rollout_frame"] for r in per_step]
    assert frames == sorted(frames) and len(set(frames)) == len(frames)  # one frame axis through every rollout
    (path,) = data["/world/r0/gripper_path"][:1]
    gripper = np.array([r["Points3D:positions"][0] for r in data["/world/r0/gripper"][: fetch.EPISODE_STEPS]])
    assert np.allclose(np.array(path["LineStrips3D:strips"][0]), gripper)


def test_recording_does_not_change_what_is_learned(tmp_path):
    a, fa = bc_run(tmp_path / "on", "bc-sequential-freeze", lr=1e-3)
    b, fb = bc_run(tmp_path / "off", "bc-sequential-freeze", record=RecordOptions(record=False), lr=1e-3)
    assert a.run_id == b.run_id
    assert (fa / "recording.rrd").exists() and not (fb / "recording.rrd").exists()
    assert metrics(fa) == metrics(fb)
    wa, wb = (torch.load(f / "checkpoint.pt", weights_only=True)["model"] for f in (fa, fb))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.mark.slow
def test_record_options_turn_rollouts_down_and_off(tmp_path):
    base = ["run", "bc-separate", "--env", "fetch-pick-place", "--episodes", "12", "--eval-every", "6", "--eval-episodes", "3"]
    base += [a for k, v in FAST.items() for a in ("--set", f"{k}={v}")]
    down = cli(*base, "--set", "record_rollouts=1", "--set", "record_every=2", "--results", str(tmp_path / "down"))
    assert down.returncode == 0, down.stderr
    (folder,) = (tmp_path / "down" / "runs").iterdir()
    data = read(folder / "recording.rrd")
    assert not any(p.startswith(("/rollouts/r1", "/world/r1")) for p in data)
    recorded_at = [r["episode"] for r in data["/rollouts/r0/info"]]
    assert recorded_at == [int(r["episode"]) for r in metrics(folder)][::2]  # every 2nd evaluation point
    spec = json.loads((folder / "spec.json").read_text())
    assert spec["record"] == {"record": True, "record_rollouts": 1, "record_every": 2}

    off = cli(*base, "--set", "record_rollouts=0", "--results", str(tmp_path / "off"))
    assert off.returncode == 0, off.stderr
    assert (tmp_path / "off" / "runs" / folder.name).is_dir()  # the same run id: options are not part of it
    data = read(tmp_path / "off" / "runs" / folder.name / "recording.rrd")
    assert "/metrics/success_rate" in data and not any(p.startswith(("/rollouts", "/world/r")) for p in data)

    again = cli(*base, "--set", "record=false", "--results", str(tmp_path / "down"))
    assert again.returncode == 0 and "already complete" in again.stdout


def test_recording_options_are_checked(tmp_path):
    for bad, message in [("record_rollouts=-1", "record_rollouts must be >= 0"), ("record_every=x", "expects int")]:
        out = cli("run", "expert", "--env", "fetch-pick-place", "--set", bad, "--results", str(tmp_path))
        assert out.returncode == 2 and message in out.stderr and out.stderr.count("\n") == 1
    out = cli("reproduce", "references", "--set", "lr=1", "--results", str(tmp_path))
    assert out.returncode == 2 and "recording options only" in out.stderr
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_committed_runs_keep_their_ids():
    """The committed store (made before recordings existed) is still found complete."""
    results = REPO / "results"
    folders = sorted(p for p in (results / "runs").iterdir() if (p / "spec.json").exists())
    assert folders
    for folder in folders:
        spec = RunSpec(**json.loads((folder / "spec.json").read_text())["spec"])
        assert run_id(spec) == folder.name
    reg = registry.load()
    # ddpg-her's thesis runs (about 4 h a seed on one core) are not in the committed store yet
    specs = [resolve(s, reg)[0] for s in load_experiment("fig12").runs("thesis") if s.algorithm != "ddpg-her"]
    assert {o.status for o in runner.stored(specs, str(results))} == {"skipped"}


def test_a_run_that_raises_leaves_a_readable_recording(tmp_path):
    out = cli("run", "crashy", "--env", "fetch-pick-place", "--results", str(tmp_path), plugins=True)
    assert out.returncode == 1 and "crashed in the middle" in out.stdout
    (folder,) = (tmp_path / "runs").iterdir()
    check = verify(folder / "recording.rrd")
    assert check.returncode == 0, check.stderr
    data = read(folder / "recording.rrd")
    assert [scalar(r) for r in data["/metrics/success_rate"]] == [float(r["success_rate"]) for r in metrics(folder)] == [1.0] * 3
    assert len(data["/world/r1/gripper"]) == 3 * fetch.EPISODE_STEPS
    assert [scalar(r) for r in data["/rollouts/r0/reward"]][-7:] == [float(t) for t in range(7)]  # the rollout it crashed in


BC = ["bc-separate", "--env", "fetch-pick-place", "--eval-every", "4", "--eval-episodes", "2", "--set", "lr=0.001",
      "--episodes", "40", "--set", "approach_episodes=20", "--set", "manipulate_episodes=10", "--set", "retract_episodes=10"]  # fmt: skip


@pytest.mark.slow
def test_a_killed_run_keeps_its_recording_and_resumes_into_a_second_part(tmp_path):
    res = tmp_path / "results"
    proc = popen("run", *BC, "--results", str(res))
    runs = res / "runs"
    assert kill_when(
        proc, lambda: runs.is_dir() and any(len(metrics_rows(f)) >= 3 and (f / "checkpoint.pt").exists() for f in runs.iterdir())
    )
    (folder,) = runs.iterdir()
    written = metrics(folder, clock=True)
    check = verify(folder / "recording.rrd", footer=False)  # killed: no footer, every flushed chunk readable
    assert check.returncode == 0, check.stderr
    curve = [scalar(r) for r in read(folder / "recording.rrd")["/metrics/success_rate"]]
    assert len(written) - 1 <= len(curve) <= len(written)  # flushed at every evaluation point
    assert curve == [float(r["success_rate"]) for r in written][: len(curve)]

    resumed = cli("run", *BC, "--results", str(res))
    assert resumed.returncode == 0 and "resumed from its checkpoint" in resumed.stderr
    parts = recording_files(folder)
    assert [p.name for p in parts] == ["recording.rrd", "recording-2.rrd"]
    assert all(verify(p).returncode == 0 for p in parts)  # the killed attempt's part got its footer on resume
    # The frame count carries on from the checkpoint: 2 recorded rollouts of 50 steps (+1 for the
    # outcome) at each of the evaluation points it kept.
    kept = int(re.search(r"\((\d+) evaluation points", resumed.stderr).group(1))
    assert min(r["rollout_frame"] for r in read(parts[1])["/rollouts/r0/action"] if "rollout_frame" in r) == kept * 2 * 51
    points = {(r["episode"], scalar(r)) for p in parts for r in read(p)["/metrics/success_rate"]}
    assert points == {(int(r["episode"]), float(r["success_rate"])) for r in metrics(folder)}


# ---------------------------------------------------------------- rrlbench view


@pytest.fixture(scope="module")
def counter_store(tmp_path_factory):
    """Three counter runs of a small experiment, and one of them again without a recording."""
    root = tmp_path_factory.mktemp("view")
    exp = root / "three.toml"
    exp.write_text('name = "three"\nseeds = 3\n[[grid]]\nalgorithms = ["counter"]\nenv = "fetch-pick-place"\nrewards = ["sparse"]\n'
                   "[profiles.quick]\nepisodes = 4\n")  # fmt: skip
    res = root / "results"
    out = cli("reproduce", str(exp), "--workers", "1", "--results", str(res), plugins=True)
    assert out.returncode == 0, out.stderr
    bare = cli("run", "counter", "--env", "fetch-pick-place", "--seed", "7", "--set", "record=false", "--results", str(res), plugins=True)
    assert bare.returncode == 0, bare.stderr
    ids = [r["run_id"] for r in csv.DictReader((res / "tables" / "three" / "runs.csv").open())]
    (bare_id,) = {p.name for p in (res / "runs").iterdir()} - set(ids)
    return exp, res, ids, bare_id


def view(*args: str) -> subprocess.CompletedProcess:
    return cli("view", *args, plugins=True)


def test_view_run_without_spawning_prints_its_recording(counter_store):
    _, res, ids, _ = counter_store
    out = view(ids[1], "--results", str(res), "--no-spawn")
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == [str(res / "runs" / ids[1] / "recording.rrd")]
    assert verify(Path(out.stdout.strip())).returncode == 0


def test_view_experiment_opens_every_run_in_one_viewer(counter_store, tmp_path):
    exp, res, ids, _ = counter_store
    out = view(str(exp), "--results", str(res), "--no-spawn")
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == [str(res / "runs" / rid / "recording.rrd") for rid in ids]
    stub = tmp_path / "viewer.sh"
    log = tmp_path / "viewer-args"
    stub.write_text(f'#!/bin/sh\nprintf "%s\\n" "$@" > {log}\n')
    stub.chmod(0o755)
    before = tree_digest(res)
    env = {**os.environ, "RRLBENCH_VIEWER": str(stub), "PYTHONPATH": os.pathsep.join([str(REPO / "tests" / "plugins"), str(REPO)])}
    spawned = subprocess.run(
        [sys.executable, "-m", "harness.cli", "view", str(exp), "--results", str(res)], capture_output=True, text=True, env=env
    )
    assert spawned.returncode == 0, spawned.stderr
    assert "opened 3 recording(s)" in spawned.stdout
    for _ in range(100):  # the viewer is started detached
        if log.exists() and log.read_text().count("\n") == 3:
            break
        subprocess.run(["sleep", "0.1"])
    assert log.read_text().splitlines() == [str(res / "runs" / rid / "recording.rrd") for rid in ids]
    assert tree_digest(res) == before


@pytest.mark.parametrize(
    "target, message",
    [
        ("no-such-run", "no run or experiment named 'no-such-run'"),
        ("references", "experiment references has no runs in"),
        ("missing.toml", "does not exist"),
        ("BARE", "has a recording"),
    ],
)
def test_view_bad_input_is_one_sentence_exit_2(counter_store, target, message):
    _, res, _, bare = counter_store
    before = tree_digest(res)
    out = view(bare if target == "BARE" else target, "--results", str(res))
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert message in out.stderr and out.stderr.count("\n") == 1 and "Traceback" not in out.stderr
    assert out.stdout == "" and tree_digest(res) == before


def test_generic_rollout_api_records_images_and_scalars_as_a_mario_plugin_would(tmp_path):
    """The calls a Mario plugin makes (no emulator needed): the frames the agent saw, the screen,
    per-step scalars; and the mario blueprint."""
    rng = np.random.default_rng(0)
    rec = Recording(tmp_path, "a3c_mario-1-1_dense_s0_000000000000", "mario-1-1", RecordOptions(rollouts=1))
    stacks = rng.integers(0, 256, (5, 4, 84, 84), dtype=np.uint8)
    x_pos = [40.0, 52.0, 61.0, 75.0, 80.0]
    with rec.rollout(0, point=0, episode=0, env_step=0, note="eval seed 1") as r:
        assert r.active and not rec.rollout(1, point=0, episode=0, env_step=0).active
        for t in range(5):
            r.image_stack("frames", stacks[t])
            r.image("screen", rng.integers(0, 256, (240, 256, 3), dtype=np.uint8), jpeg_quality=80)
            r.scalar("x_pos", x_pos[t])
            r.scalar("progress", (x_pos[t] - 40) / 3226)
            r.scalar("reward_ext", 0.1 * t)
            r.scalar("reward_int", 0.01 * t)
            r.next()
        r.outcome(flag=0.0)
    rec.row({"episode": 0, "env_step": 0, "wall_s": 1.0, "progress_mean": 0.5, "progress_max": 0.6, "flag_rate": 0.0})
    rec.close()
    path = tmp_path / "recording.rrd"
    assert verify(path).returncode == 0
    data = read(path)
    assert [scalar(r) for r in data["/rollouts/r0/x_pos"]] == x_pos
    assert [r["rollout_step"] for r in data["/rollouts/r0/reward_int"]] == list(range(5))
    frames = data["/rollouts/r0/frames"]
    assert len(frames) == 5 and "Image:buffer" in frames[0]
    assert np.array_equal(
        np.frombuffer(bytes(frames[2]["Image:buffer"][0]), np.uint8).reshape(84, 4 * 84), np.concatenate(list(stacks[2]), axis=1)
    )
    screens = data["/rollouts/r0/screen"]
    assert len(screens) == 5 and screens[0]["EncodedImage:media_type"] == ["image/jpeg"]
    assert [scalar(r) for r in data["/metrics/progress_mean"]] == [0.5]
    views = {"learning curve", "other metrics", "r0 screen", "r0 frames the agent saw", "x position", "progress"}
    check_layout(path, data, views | {"extrinsic and intrinsic reward"})


def test_a3c_icm_evaluation_records_frames_screen_and_figures(tmp_path):
    """The Mario side through the real plugin: one worker, 100 steps, one evaluation episode per
    point, so each point's recorded rollout is its whole evaluation."""
    args = ["run", "a3c-icm", "--env", "mario-1-1", "--reward", "dense", "--steps", "100", "--eval-every", "100"]
    args += ["--eval-episodes", "1", "--set", "workers=1", "--set", "n_steps=20", "--set", "stall_steps=30", "--results", str(tmp_path)]
    out = cli(*args)
    assert out.returncode == 0, out.stderr
    (folder,) = (tmp_path / "runs").iterdir()
    assert verify(folder / "recording.rrd").returncode == 0
    data = read(folder / "recording.rrd")
    rows = metrics(folder)
    assert [r["env_step"] for r in data["/rollouts/r0/info"]] == [int(r["env_step"]) for r in rows] == [0, 100]
    for name in ("progress_max", "return_int"):
        assert [scalar(r) for r in data[f"/rollouts/r0/{name}"]] == pytest.approx([float(r[name]) for r in rows])
    steps = len(data["/rollouts/r0/x_pos"])
    assert steps == len(data["/rollouts/r0/screen"]) == len(data["/rollouts/r0/frames"]) == len(data["/rollouts/r0/reward_int"])
    for row in rows:  # the best progress of each recorded step sequence is the point's progress_max
        progress = [scalar(r) for r in data["/rollouts/r0/progress"] if r["env_step"] == int(row["env_step"])]
        assert max(progress) == pytest.approx(float(row["progress_max"]))
    assert data["/rollouts/r0/screen"][0]["EncodedImage:media_type"] == ["image/jpeg"]
    views = {"learning curve", "other metrics", "r0 screen", "r0 frames the agent saw", "x position", "progress"}
    check_layout(folder / "recording.rrd", data, views | {"extrinsic and intrinsic reward"})
