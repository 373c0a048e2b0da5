import csv
import json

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
