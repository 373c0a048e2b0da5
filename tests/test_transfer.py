"""Run folders carried between stores (harness/transfer.py): what a Ray task without the results folder
sends back is written into the driver's store whole, and a complete run there is never overwritten."""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import tree_digest
from harness import registry, runner, transfer
from harness.resolve import resolve
from harness.spec import RunSpec
from harness.store import Store


def run(root: Path, seed: int = 0) -> str:
    spec = resolve(RunSpec(algorithm="random", env="cartpole", reward="dense", seed=seed, steps=200, eval_every=100), registry.load())[0]
    out = runner.execute(spec, str(root))
    assert out.status == "done", out.error
    return out.run_id


def test_a_run_folder_packed_on_a_node_arrives_whole_in_the_drivers_store(tmp_path):
    rid = run(tmp_path / "node")
    files = transfer.pack(tmp_path / "node", transfer.folders([rid]))
    assert f"runs/{rid}/summary.json" in files and not any(k.startswith("rebuilt/") for k in files)
    assert transfer.receive(files, tmp_path / "driver") == []
    assert Store(tmp_path / "driver").is_complete(rid)
    assert tree_digest(tmp_path / "driver" / "runs") == tree_digest(tmp_path / "node" / "runs")
    assert list((tmp_path / "driver" / transfer.INCOMING).iterdir()) == []  # nothing left staged


def test_a_complete_run_is_kept_and_an_unfinished_one_replaced(tmp_path):
    rid = run(tmp_path / "node")
    files = transfer.pack(tmp_path / "node", transfer.folders([rid]))
    driver = tmp_path / "driver"
    run(driver)  # the same spec, complete in the driver's store already
    before = tree_digest(driver / "runs")
    tampered = {**files, f"runs/{rid}/metrics.csv": b"episode,env_step\n"}
    notes = transfer.receive(tampered, driver)
    assert notes == [f"runs/{rid} was already complete in the store: kept it, not the copy the task sent"]
    assert tree_digest(driver / "runs") == before
    # An unfinished attempt (no summary.json) is replaced by the finished folder.
    (driver / "runs" / rid / "summary.json").unlink()
    (driver / "runs" / rid / "failed.json").write_text("{}")
    assert transfer.receive(files, driver) == []
    assert Store(driver).is_complete(rid) and not (driver / "runs" / rid / "failed.json").exists()


def test_unpack_seeds_a_nodes_store_and_a_path_outside_a_run_folder_is_refused(tmp_path):
    rid = run(tmp_path / "a")
    files = transfer.pack(tmp_path / "a", transfer.folders([rid, "nothing_here_s0_000000000000"]))
    transfer.unpack(files, tmp_path / "b")
    assert Store(tmp_path / "b").is_complete(rid)
    for bad in ("../x", "runs/../../etc/passwd", "tables/x/y", "/abs/runs/r/x", "runs/r/sub/x"):
        with pytest.raises(ValueError):
            transfer.receive({bad: b"x"}, tmp_path / "c")
    assert not (tmp_path / "c" / "runs").exists()
