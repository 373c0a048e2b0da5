"""Env families: the names a spec may use and the reward settings each offers.

The table is explicit (no discovery): a family is a name, its reward settings and the module that
builds it, imported only when a run needs it so that `rrlbench list` stays fast.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EnvFamily:
    name: str
    rewards: tuple[str, ...]
    module: str  # the adapter module, e.g. "harness.envs.fetch"
    description: str
    summary_keys: tuple[str, ...]  # figures every run's summary.json must carry


FAMILIES: dict[str, EnvFamily] = {
    f.name: f
    for f in (
        EnvFamily(
            "fetch-pick-place",
            ("sparse", "dense"),
            "harness.envs.fetch",
            "Gymnasium-Robotics FetchPickAndPlace-v4 (sparse) / FetchPickAndPlaceDense-v4 (dense), 50 steps",
            ("success_rate",),
        ),
        EnvFamily(
            "mario-1-1",
            ("dense", "sparse", "none"),
            "harness.envs.mario",
            "Super Mario Bros 1-1 on the NES emulator (gymnasium-mariobros), 7 actions, skip 4, 84x84 grey x4, one life",
            ("progress_mean", "progress_max", "flag_rate"),
        ),
    )
}
