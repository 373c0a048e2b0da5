"""Synthetic results stores with known numbers: run folders exactly as the runner writes them."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

from harness import registry
from harness.atomic import atomic_write_json, atomic_write_text
from harness.resolve import resolve
from harness.spec import RunSpec, load_experiment, run_id
from harness.store import Store

SYNTHETIC_FIG11 = Path(__file__).parent / "data" / "synthetic_fig11.toml"  # fig11's grid, a made-up 10M-step profile
PROVENANCE = {"git_commit": "0" * 40, "git_dirty": False, "python": "3.11.7", "platform": "test", "packages": {"rrlbench": "0.1.0"}}


def write_run(
    root: Path,
    spec: RunSpec,
    rows: list[dict[str, Any]],
    figures: dict[str, Any] | None = None,
    status: str = "complete",
    provenance: dict[str, Any] | None = None,
) -> str:
    """A run folder for `spec` (resolved, or as a profile gives it): spec.json, metrics.csv and,
    complete, summary.json with the metrics checksum; failed: failed.json instead."""
    rid = run_id(spec)
    store = Store(root)
    folder = store.run_dir(rid)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_json(
        folder / "spec.json", {"run_id": rid, "spec": spec.to_dict(), "device": "cpu", "provenance": provenance or PROVENANCE}
    )
    columns = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(folder / "metrics.csv", buf.getvalue())
    if status == "failed":
        store.fail(rid, "RuntimeError: boom", "")
    elif status == "complete":
        last = rows[-1]
        base = {"run_id": rid, "algorithm": spec.algorithm, "env": spec.env, "reward": spec.reward, "seed": spec.seed}
        store.finish(rid, {**base, "episodes": last["episode"], "env_steps": last["env_step"], "wall_s": last["wall_s"], **(figures or {})})
    return rid


def fetch_rows(successes: list[float], every: int = 2, stages: list[str] | None = None) -> list[dict[str, Any]]:
    """metrics.csv rows of a Fetch run: one evaluation point every `every` episodes, a final row."""
    rows = []
    for i, s in enumerate(successes):
        row = {"episode": i * every, "env_step": i * every * 50, "wall_s": 0.1 * i}
        if stages:
            row["stage"] = stages[i]
        rows.append(row | {"success_rate": s})
    if stages:
        rows.append({**rows[-1], "stage": "final"})
    return rows


MARIO_COLUMNS = (
    "episode", "env_step", "wall_s", "progress_mean", "progress_max", "flag_rate", "return_ext", "return_int",
    "loss_policy", "loss_value", "entropy", "loss_inverse", "loss_forward",
)  # fmt: skip


def mario_rows(progress: list[float], every: int) -> list[dict[str, Any]]:
    """metrics.csv rows of a Mario run as the fig11 contract gives them (one per evaluation point)."""
    rows = []
    for i, p in enumerate(progress):
        row = dict.fromkeys(MARIO_COLUMNS, "")
        row |= {"episode": 10 * i, "env_step": i * every, "wall_s": 1.0 * i, "progress_mean": p, "progress_max": min(1.0, p + 0.1)}
        rows.append(row | {"flag_rate": 0.0, "return_ext": 1.0})
    return rows


# Fig. 11 against the contract main's fig11 will write: final progress per seed of each cell.
FIG11 = {
    ("a3c", "dense"): [0.5, 0.6, 0.7],
    ("a3c", "sparse"): [0.2, 0.21, 0.22],
    ("a3c-icm", "dense"): [0.6, 0.7, 0.8],
    ("a3c-icm", "sparse"): [0.4, 0.5, 0.6],
    ("a3c-icm", "none"): [0.45, 0.5, 0.55],
    ("random", "none"): [0.2, 0.21, 0.22],
}


def fig11_store(root: Path, values: dict | None = None) -> Path:
    """A fig11 store after the contract main's fig11 will write; `values`: final progress per seed of each cell."""
    exp = load_experiment(str(SYNTHETIC_FIG11))
    reg = registry.load()
    for template in exp.runs():
        for seed, final in enumerate((values or FIG11)[(template.algorithm, template.reward)]):
            if final is None:
                continue
            spec = type(template)(**{**template.to_dict(), "seed": seed})
            spec = resolve(spec, reg)[0]  # as the runner stores it (every default filled in)
            rows = mario_rows([0.1, (0.1 + final) / 2, final], every=5_000_000)
            figures = {"progress_mean": final, "progress_max": min(1.0, final + 0.1), "flag_rate": 0.0}
            write_run(root, spec, rows, figures)
    return root
