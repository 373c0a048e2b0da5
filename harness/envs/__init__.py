"""Env families: the names a spec may use, the reward settings each offers, and the figures it reports.

The table is explicit (no discovery). Each family owns its headline metrics, the figures every
run's summary.json carries and that the CLI, tables, claims, comparisons and recordings lead
with, in this order; the adapters (harness.envs.fetch, harness.envs.mario) are imported only when
a run needs them, so that `rrlbench list` stays fast (harness.envs.classic: CartPole and MountainCar).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Metric:
    """A headline figure of an env family, in [0, 1] (CartPole's `return_mean` aside: 0 to 500)."""

    name: str
    description: str
    higher_is_better: bool = True


@dataclass(frozen=True)
class EnvFamily:
    name: str
    rewards: tuple[str, ...]  # reward settings, the first the default
    description: str
    metrics: tuple[Metric, ...]  # headline figures every summary.json carries; the first is the learning curve's
    counter: str  # how training progress is counted beside them: "episodes" or "env_steps"
    thesis_budget: tuple[str, int] | None = None  # the thesis's largest run budget here, ("episodes" | "steps", amount)

    @property
    def metric_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.metrics)

    @property
    def headline(self) -> tuple[str, ...]:
        """The figures tables lead with: the metrics, then the progress counter."""
        return (*self.metric_names, self.counter)


FAMILIES: dict[str, EnvFamily] = {
    f.name: f
    for f in (
        EnvFamily(
            "fetch-pick-place",
            ("sparse", "dense"),
            "Gymnasium-Robotics FetchPickAndPlace-v4 (sparse) / FetchPickAndPlaceDense-v4 (dense), 50 steps",
            (Metric("success_rate", "fraction of evaluation episodes with the block at the goal at their end"),),
            "episodes",
            ("episodes", 20_000),  # e2e BC, Fig. 12
        ),
        EnvFamily(
            "fetch-reach",
            ("sparse",),
            "Gymnasium-Robotics FetchReach-v4: the gripper to a goal point, sparse -1 / 0 reward, 50 steps",
            (Metric("success_rate", "fraction of evaluation episodes with the gripper within 5 cm of the goal at their end"),),
            "episodes",
        ),
        EnvFamily(
            "fetch-push",
            ("sparse",),
            "Gymnasium-Robotics FetchPush-v4: the block pushed to a goal on the table, gripper closed, sparse -1 / 0, 50 steps",
            (Metric("success_rate", "fraction of evaluation episodes with the block within 5 cm of the goal at their end"),),
            "episodes",
        ),
        EnvFamily(
            "mario-1-1",
            ("dense", "sparse", "none"),
            "Super Mario Bros 1-1 on the NES emulator (gymnasium-mariobros), 7 actions, skip 4, 84x84 grey x4, one life",
            (
                Metric("progress_mean", "mean over evaluation episodes of the fraction of 1-1 covered"),
                Metric("progress_max", "the furthest fraction of 1-1 any evaluation episode covered"),
                Metric("flag_rate", "fraction of evaluation episodes that reached the flag"),
            ),
            "env_steps",
            ("steps", 10_000_000),  # A3C / ICM, Fig. 11 (docs/design.md, "Mario protocol")
        ),
        EnvFamily(
            "cartpole",
            ("dense",),
            "Gymnasium CartPole-v1: 2 actions, 4-d state, +1 a step, truncated at 500 steps",
            (
                Metric("return_mean", "mean evaluation return (steps the pole stayed up, 500 at most; random: about 20)"),
                Metric("progress_mean", "mean evaluation return / 500"),
            ),
            "env_steps",
        ),
        EnvFamily(
            "mountain-car",
            ("sparse", "none"),
            "Gymnasium MountainCar-v0: 3 actions, 2-d state scaled to [-1, 1], sparse: +1 at the flag, truncated at 200 steps",
            (Metric("success_rate", "fraction of evaluation episodes that reached the flag"),),
            "env_steps",
        ),
        EnvFamily(
            "frozen-lake",
            ("sparse", "none"),
            "Gymnasium FrozenLake-v1, 12x12 ice without holes, not slippery, 22 steps (the shortest path), one-hot cell, +1 at the goal",
            (Metric("success_rate", "fraction of evaluation episodes that reached the goal"),),
            "env_steps",
        ),
    )
}


def headline_metrics() -> tuple[str, ...]:
    """Every family's metrics, in table order (for tables that mix families)."""
    return tuple(dict.fromkeys(m for f in FAMILIES.values() for m in f.metric_names))
