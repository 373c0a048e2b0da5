"""What the harness refuses before anything runs, and what it refuses to trust afterwards: non-finite
and out-of-range values, absurd bounds, files replaced behind a run id, summaries edited by hand."""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

from conftest import cli, tree_digest
from harness import checkpoint, registry
from harness.errors import InputError
from harness.plugin import Algorithm, input_file
from harness.resolve import resolve
from harness.spec import RunSpec, run_id
from harness.store import Store

BC = ("run", "bc-e2e", "--env", "fetch-pick-place", "--episodes", "4", "--eval-every", "2", "--eval-episodes", "2")


def refused(tmp_path: Path, *args: str, plugins: bool = False) -> str:
    """Run a command that must be refused: exit 2, one line on stderr, nothing written."""
    res = tmp_path / "results"
    out = cli(*args, "--results", str(res), plugins=plugins)
    assert out.returncode == 2, out.stdout + out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
    assert tree_digest(res) == {}
    return out.stderr


@pytest.mark.parametrize(
    "args, says",
    [
        (("--set", "lr=inf"), "finite"),
        (("--set", "lr=nan"), "finite"),
        (("--set", "lr=-1e-4"), "must be positive"),
    ],
)
def test_non_finite_or_out_of_range_bc_values_are_one_sentence(tmp_path, args, says):
    assert says in refused(tmp_path, *BC, *args)


@pytest.mark.parametrize("key", ["max_grad_norm=-1", "lr=0", "workers=1000", "entropy_coef=-0.1"])
def test_a3c_values_that_would_diverge_or_spawn_without_end_are_one_sentence(tmp_path, key):
    assert "a3c" in refused(tmp_path, "run", "a3c", "--env", "mario-1-1", "--steps", "100", "--set", key)


@pytest.mark.parametrize(
    "args, says",
    [
        (("run", "expert", "--env", "fetch-pick-place", "--seed", "9" * 250), "must lie in"),
        (("run", "expert", "--env", "fetch-pick-place", "--episodes", str(10**12)), "beyond"),
        (("reproduce", "references", "--seeds", "1000000000", "--no-run"), "more than the 1000"),
        (("reproduce", "references", "--workers", "1000"), "--oversubscribe"),
    ],
)
def test_absurd_bounds_are_one_sentence(tmp_path, args, says):
    assert says in refused(tmp_path, *args)


def test_a_run_whose_training_diverges_fails_with_that_reason(tmp_path):
    res = tmp_path / "results"
    out = cli(*BC, "--set", "lr=1e30", "--results", str(res), cwd=tmp_path)  # MuJoCo logs the instability to ./MUJOCO_LOG.TXT
    assert out.returncode == 1, out.stdout + out.stderr
    (folder,) = (res / "runs").iterdir()
    assert not (folder / "summary.json").exists()
    assert "non-finite" in json.loads((folder / "failed.json").read_text())["error"]


@pytest.fixture(scope="module")
def expert_run(tmp_path_factory) -> tuple[Path, Path]:
    res = tmp_path_factory.mktemp("trust") / "results"
    out = cli("run", "expert", "--env", "fetch-pick-place", "--episodes", "3", "--results", str(res), "--set", "record=false")
    assert out.returncode == 0, out.stderr
    (folder,) = (res / "runs").iterdir()
    return res, folder


@pytest.mark.parametrize("edit", [1.0 / 4, float("nan")], ids=["figure-changed", "figure-nan"])
def test_an_edited_summary_is_not_trusted_and_the_run_is_redone(expert_run, edit):
    res, folder = expert_run
    original = (folder / "summary.json").read_text()
    doc = json.loads(original)
    assert doc["success_rate"] == 1.0
    (folder / "summary.json").write_text(json.dumps({**doc, "success_rate": edit}))
    summary, problem = Store(res).verify(folder.name)
    assert summary is None and problem is not None
    out = cli("run", "expert", "--env", "fetch-pick-place", "--episodes", "3", "--results", str(res), "--set", "record=false")
    assert out.returncode == 0 and "redoing the run" in out.stderr, out.stderr
    assert json.loads((folder / "summary.json").read_text())["success_rate"] == 1.0


def test_a_summary_without_its_own_checksum_is_still_checked_against_metrics(expert_run):
    res, folder = expert_run
    original = (folder / "summary.json").read_text()
    doc = json.loads(original)
    del doc["summary_sha256"]  # as the runs made before the checksum existed
    try:
        (folder / "summary.json").write_text(json.dumps(doc))
        assert Store(res).verify(folder.name)[0] is not None
        (folder / "summary.json").write_text(json.dumps({**doc, "success_rate": 0.5}))
        assert "last row of metrics.csv" in str(Store(res).verify(folder.name)[1])
        (folder / "summary.json").write_text(json.dumps({**doc, "summary_sha256": "0" * 64}))
        assert "its own checksum" in str(Store(res).verify(folder.name)[1])
    finally:
        (folder / "summary.json").write_text(original)  # the module's other tests use this run


# ---------------------------------------------------------------- files named by a config


@dataclass(frozen=True)
class Reads:
    model: str = input_file()  # a file the run reads


def _reader() -> registry.Registry:
    algo = Algorithm("reader", {"fetch-pick-place": ("sparse",)}, Reads, lambda ctx: {})
    return registry.Registry({"reader": algo}, {})


def test_a_file_replaced_at_the_same_path_is_another_run(tmp_path):
    reg = _reader()
    path = tmp_path / "model.pt"
    path.write_bytes(b"first weights")
    spec = RunSpec("reader", "fetch-pick-place", "sparse", config={"model": str(path)})
    first = run_id(resolve(spec, reg)[0])
    assert first == run_id(resolve(spec, reg)[0])
    path.write_bytes(b"other weights")
    second = run_id(resolve(spec, reg)[0])
    assert second != first
    path.write_bytes(b"first weights")
    assert run_id(resolve(spec, reg)[0]) == first
    # without a file the spec has no inputs, and its id is what it was before inputs existed
    plain, _ = resolve(RunSpec("reader", "fetch-pick-place", "sparse"), reg)
    assert "inputs" not in plain.to_dict() and plain.inputs == {}


def test_a_config_naming_a_fifo_is_refused_before_anything_reads_it(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="not a regular file"):
        resolve(RunSpec("reader", "fetch-pick-place", "sparse", config={"model": str(fifo)}), _reader())


def test_a_checkpoint_that_unpacks_to_too_much_is_refused_before_loading(tmp_path, monkeypatch):
    monkeypatch.setattr(checkpoint, "MAX_UNPACKED", 1 << 20)
    bomb = tmp_path / "bomb.pt"
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("archive/data.pkl", b"\0" * (2 << 20))
    assert bomb.stat().st_size < 100_000
    with pytest.raises(InputError, match="unpacks to 2 MiB"):
        checkpoint.load(bomb)


# ---------------------------------------------------------------- smaller refusals


GRID = """name = "dup"
[[grid]]
algorithms = ["expert"]
env = "fetch-pick-place"
rewards = ["sparse"]
"""


def test_an_experiment_naming_a_cell_twice_or_overriding_an_algorithm_it_lacks_is_one_sentence():
    from harness.spec import parse_experiment

    with pytest.raises(InputError, match="more than once"):
        parse_experiment(GRID + GRID.split("\n", 1)[1] + "[profiles.quick]\nepisodes = 2\n", "dup.toml")
    with pytest.raises(InputError, match="'random', which is in no grid"):
        parse_experiment(GRID + "[profiles.quick]\nepisodes = 2\n[profiles.quick.algorithms]\nrandom = { episodes = 3 }\n", "dup.toml")


def test_empty_results_path_and_self_comparisons_are_one_sentence(tmp_path, expert_run):
    res, _ = expert_run
    out = cli("run", "expert", "--env", "fetch-pick-place", "--results", "")
    assert out.returncode == 2 and "empty path" in out.stderr
    out = cli("compare", str(res), str(res), "--out", str(tmp_path / "t"))
    assert out.returncode == 0 and "note: baseline and candidate are the same results folder" in out.stderr
    (tmp_path / "afile").write_text("x")
    out = cli("compare", str(res), str(tmp_path), "--out", str(tmp_path / "afile"))
    assert out.returncode == 2 and "is a file" in out.stderr


def test_every_file_of_a_run_is_readable_like_any_file_the_user_makes(expert_run):
    from harness.atomic import FILE_MODE

    _, folder = expert_run
    modes = {p.name: p.stat().st_mode & 0o777 for p in folder.iterdir()}
    assert set(modes.values()) == {FILE_MODE}, modes


@pytest.mark.slow
def test_a_full_disk_is_one_sentence_exit_1_and_nothing_half_written_counts_as_complete(tmp_path):
    import subprocess

    disk = tmp_path / "disk"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=300k", "tmpfs", str(disk)], capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here")
    try:
        out = cli("run", "expert", "--env", "fetch-pick-place", "--episodes", "20", "--eval-every", "1", "--results", str(disk / "r"))
        assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr
        assert "No space left on device" in out.stderr or "FAILED" in out.stdout
        for folder in (disk / "r" / "runs").iterdir():
            assert Store(disk / "r").summary(folder.name) is None  # not complete, whatever was written
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)


def test_the_plugins_config_keys_that_name_files_are_declared_inputs():
    import dataclasses

    from algorithms.reactive_bc import BCConfig, ReactiveConfig
    from algorithms.temporal_cortex import CortexConfig
    from harness.plugin import INPUT_FILE

    for config, key in ((BCConfig, "init_from"), (ReactiveConfig, "init_from"), (CortexConfig, "behaviours")):
        assert {f.name for f in dataclasses.fields(config) if f.metadata.get(INPUT_FILE)} == {key}


def test_a_budget_far_beyond_the_thesis_gets_a_note_with_the_time_stored_runs_predict(tmp_path):
    from synth import fetch_rows, write_run

    from harness.estimate import budget_notes

    reg = registry.load()
    spec, _ = resolve(RunSpec("bc-e2e", "fetch-pick-place", "sparse", 0, episodes=8, eval_every=4, eval_episodes=2), reg)
    root = tmp_path / "res"
    write_run(root, spec, fetch_rows([0.0, 0.1]), {"success_rate": 0.1, "wall_s": 4.0})  # 0.5 s an episode
    huge, _ = resolve(RunSpec("bc-e2e", "fetch-pick-place", "sparse", 0, episodes=400_000), reg)
    (note,) = budget_notes([huge], root)
    assert "400,000 episodes is 20x the thesis's 20,000" in note and "about 2.3 days a run" in note  # 400000 x 0.5 s
    assert "holds no complete bc-e2e run" in budget_notes([huge], tmp_path / "empty")[0]
    thesis, _ = resolve(RunSpec("bc-e2e", "fetch-pick-place", "sparse", 0, episodes=20_000), reg)
    assert budget_notes([thesis], root) == []  # the thesis's own budget: no note
