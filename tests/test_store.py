import csv
import json
from pathlib import Path

from harness import registry, runner
from harness.atomic import atomic_write_json, atomic_write_text
from harness.resolve import resolve
from harness.spec import RunSpec, run_id
from harness.store import Store


def without_wall(text: str) -> list[list[str]]:
    """metrics.csv rows without the wall-clock column."""
    rows = list(csv.reader(text.splitlines()))
    keep = [i for i, name in enumerate(rows[0]) if name != "wall_s"]
    return [[row[i] for i in keep] for row in rows]


def counter_spec(**kw):
    return resolve(RunSpec("counter", "fetch-pick-place", "sparse", **kw), registry.load())[0]


def test_atomic_write_leaves_only_the_file(tmp_path):
    atomic_write_text(tmp_path / "a" / "x.txt", "hello")
    atomic_write_json(tmp_path / "a" / "y.json", {"b": 1})
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["x.txt", "y.json"]
    assert json.loads((tmp_path / "a" / "y.json").read_text()) == {"b": 1}


def test_finished_run_is_skipped_and_unfinished_is_rerun(tmp_path, test_plugins):
    spec = counter_spec()
    first = runner.execute(spec, str(tmp_path))
    assert first.status == "done"
    folder = Store(tmp_path).run_dir(first.run_id)
    assert sorted(p.name for p in folder.iterdir()) == ["metrics.csv", "recording.rrd", "spec.json", "summary.json"]
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    again = runner.execute(spec, str(tmp_path))
    assert again.status == "skipped" and again.summary == first.summary
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before

    (folder / "summary.json").unlink()  # as if the run had died before its last write
    (folder / "metrics.csv").write_text("half a fi")
    redo = runner.execute(spec, str(tmp_path))
    assert redo.status == "done"
    assert without_wall(redo_csv := (folder / "metrics.csv").read_text()) == without_wall(before["metrics.csv"].decode())
    assert redo_csv.count("\n") == 2  # header and the one evaluation row: the half-written file is gone


def test_corrupt_or_foreign_summary_is_not_trusted(tmp_path, test_plugins):
    spec = counter_spec(seed=3)
    rid = run_id(spec)
    store = Store(tmp_path)
    store.run_dir(rid).mkdir(parents=True)
    (store.run_dir(rid) / "summary.json").write_text('{"run_id": "trunc')
    assert not store.is_complete(rid)
    (store.run_dir(rid) / "summary.json").write_text('{"run_id": "someone-else"}')
    assert not store.is_complete(rid)
    assert runner.execute(spec, str(tmp_path)).status == "done"
    assert store.is_complete(rid)


def test_spec_json_has_provenance(tmp_path, test_plugins):
    out = runner.execute(counter_spec(), str(tmp_path))
    doc = json.loads((Store(tmp_path).run_dir(out.run_id) / "spec.json").read_text())
    assert doc["spec"]["config"] == {"lr": 0.1, "layers": 2, "freeze": False, "tag": "x", "delay": 0.0}
    prov = doc["provenance"]
    assert prov["torch_threads"] == 1
    assert prov["packages"]["mujoco"] and prov["packages"]["torch"]
    assert "git_commit" in prov and prov["python"].startswith("3.")


def test_run_ids_with_path_parts_are_refused(tmp_path):
    import pytest

    from harness.errors import InputError

    for bad in ("../x", "a/b", "", ".hidden"):
        with pytest.raises(InputError):
            Store(tmp_path).run_dir(bad)


def test_starting_a_run_again_clears_what_a_cut_off_write_left(tmp_path):
    """A kill mid-write leaves atomic_write's temporary file (it keeps its file's suffix) or a recording
    being sealed; the next attempt of the run starts without them."""
    store = Store(tmp_path)
    folder = store.run_dir("expert_fetch-pick-place_sparse_s0_0123456789ab")
    folder.mkdir(parents=True)
    leftovers = [folder / ".metrics.csv.k2j3h4.tmp.csv", folder / ".spec.json.x9y8.tmp.json", folder / ".recording.rrd.sealing.tmp"]
    for path in leftovers:
        path.write_text("half")
    store.begin(folder.name, {"run_id": folder.name, "provenance": {}})
    assert sorted(p.name for p in folder.iterdir()) == ["spec.json"]


# ---------------------------------------------------------------- a run is complete only when all its files agree


def test_a_run_folder_without_its_spec_json_is_damaged_and_redone(tmp_path, test_plugins):
    """A folder deleted under its run used to be filled again without spec.json and then trusted
    for ever ("already complete"), while reports could not see it (issue 40, defect 2)."""
    spec = counter_spec(seed=5)
    first = runner.execute(spec, str(tmp_path))
    folder = Store(tmp_path).run_dir(first.run_id)
    (folder / "spec.json").unlink()
    summary, problem = Store(tmp_path).verify(first.run_id)
    assert summary is None and "spec.json is missing" in str(problem)
    redo = runner.execute(spec, str(tmp_path))
    assert redo.status == "done" and any("spec.json is missing" in n and "redoing the run" in n for n in redo.notes)
    assert json.loads((folder / "spec.json").read_text())["run_id"] == first.run_id and Store(tmp_path).is_complete(first.run_id)


def test_a_spec_json_edited_or_naming_another_run_is_damaged(tmp_path, test_plugins):
    out = runner.execute(counter_spec(seed=6), str(tmp_path))
    store, folder = Store(tmp_path), Store(tmp_path).run_dir(out.run_id)
    original = (folder / "spec.json").read_text()
    doc = json.loads(original)
    (folder / "spec.json").write_text(json.dumps({**doc, "spec": {**doc["spec"], "config": {**doc["spec"]["config"], "lr": 0.5}}}))
    assert "does not give its run id" in str(store.verify(out.run_id)[1])
    (folder / "spec.json").write_text(json.dumps({**doc, "run_id": "counter_fetch-pick-place_sparse_s6_000000000000"}))
    assert "names another run" in str(store.verify(out.run_id)[1])
    (folder / "spec.json").write_text(original)
    assert store.is_complete(out.run_id)


def test_the_recording_size_and_checksum_are_recorded_and_a_cut_recording_is_damaged(tmp_path, test_plugins):
    """A truncated recording.rrd in a finished run used to be trusted (issue 40, defect 5)."""
    from harness.store import file_sha256

    spec = counter_spec(seed=7)
    out = runner.execute(spec, str(tmp_path))
    store, folder = Store(tmp_path), Store(tmp_path).run_dir(out.run_id)
    rrd = folder / "recording.rrd"
    record = json.loads((folder / "summary.json").read_text())["recording_files"]
    assert record == {"recording.rrd": {"bytes": rrd.stat().st_size, "sha256": file_sha256(rrd)}}
    whole = rrd.read_bytes()
    rrd.write_bytes(whole[: len(whole) // 2])
    summary, problem = store.verify(out.run_id)
    assert summary is None and "recording.rrd is truncated" in str(problem)
    rrd.write_bytes(whole[:-1] + bytes([whole[-1] ^ 1]))  # same size, one bit flipped
    assert "recording.rrd does not match the checksum" in str(store.verify(out.run_id)[1])
    redo = runner.execute(spec, str(tmp_path))
    assert redo.status == "done" and any("redoing the run" in n for n in redo.notes) and store.is_complete(out.run_id)
    rrd.unlink()  # a store that keeps no recordings (the committed one): complete
    assert store.is_complete(out.run_id)


def test_runs_made_before_the_recording_record_stay_complete_and_their_recordings_are_checked_for_a_footer(tmp_path, test_plugins):
    import shutil

    from harness.store import summary_sha256

    spec = counter_spec(seed=8)
    out = runner.execute(spec, str(tmp_path))
    store, folder = Store(tmp_path), Store(tmp_path).run_dir(out.run_id)
    doc = json.loads((folder / "summary.json").read_text())
    old = {k: v for k, v in doc.items() if k not in ("recording_files", "summary_sha256")}
    (folder / "summary.json").write_text(json.dumps({**old, "summary_sha256": summary_sha256(old)}))
    assert store.is_complete(out.run_id)  # a whole recording beside an old summary
    whole = (folder / "recording.rrd").read_bytes()
    (folder / "recording.rrd").write_bytes(whole[:-40])
    assert "recording.rrd is truncated (it has no RRD footer)" in str(store.verify(out.run_id)[1])
    (folder / "recording.rrd").unlink()
    assert store.is_complete(out.run_id)
    # Every committed run (made before the record existed) is complete, with its id unchanged.
    for root in ("results/runs", "results/golden/runs"):
        runs = Path(__file__).parent.parent / root
        copy = tmp_path / root
        shutil.copytree(runs, copy / "runs")
        damaged = {d.name: Store(copy).verify(d.name)[1] for d in sorted((copy / "runs").iterdir())}
        assert {k: v for k, v in damaged.items() if v} == {} and len(damaged) > 50


def test_a_folder_deleted_under_its_run_is_not_filled_again_nor_counted_complete(tmp_path, monkeypatch):
    """The run's next writes fail instead of creating the folder again (issue 40, defect 2)."""
    import shutil
    from dataclasses import dataclass

    from harness.plugin import Algorithm

    @dataclass(frozen=True)
    class Nothing:
        pass

    def train(ctx):
        ctx.log(episode=1, env_step=50, success_rate=0.5)
        shutil.rmtree(ctx.run_dir)  # the user's rm -r while the run goes on
        ctx.log(episode=2, env_step=100, success_rate=0.5)
        return {"episodes": 2, "env_steps": 100, "success_rate": 0.5}

    algo = Algorithm("vanisher", {"fetch-pick-place": ("sparse",)}, Nothing, train, default_budget=2)
    reg = registry.Registry({"vanisher": algo}, {})
    monkeypatch.setattr(registry, "load", lambda: reg)
    spec = resolve(RunSpec("vanisher", "fetch-pick-place", "sparse"), reg)[0]
    out = runner.execute(spec, str(tmp_path))
    assert out.status == "failed" and out.error == "its run folder was deleted while it ran (nothing of it is kept; a rerun redoes it)"
    assert not Store(tmp_path).run_dir(out.run_id).exists()
    assert runner.stored([spec], str(tmp_path))[0].status == "pending"
