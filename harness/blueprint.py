"""The layout a run's Rerun recording opens with, per env family: learning curves beside the scene."""

from __future__ import annotations

from typing import Any

from harness.envs import FAMILIES


def blueprint(env: str, slots: int, states: tuple[str, ...] = ("behaviour",)) -> Any:
    """The layout a recording opens with: curves beside the scene, per env family. (View contents
    list every rollout slot: entity filters know `/**` but no `*` in the middle of a path.)"""
    import rerun.blueprint as rrb

    def each(*names: str) -> list[str]:
        return [f"/rollouts/r{j}/{name}" for j in range(slots) for name in names]

    family = FAMILIES.get(env)
    first = [f"/metrics/{m}" for m in family.metric_names] if family else ["/metrics/**"]
    curves = rrb.Vertical(
        rrb.TimeSeriesView(name="learning curve", origin="/metrics", contents=first),
        rrb.TimeSeriesView(
            name="other metrics", origin="/metrics", contents=["+ /metrics/**", "- /metrics/wall_s", *[f"- {p}" for p in first]]
        ),
        row_shares=[2, 1],
    )
    if slots == 0:
        scene: Any = rrb.TextLogView(name="stages", origin="/metrics")
    elif env.startswith("fetch-"):  # every Fetch family (FetchReach has no block and no behaviour)
        scene = rrb.Vertical(
            rrb.Spatial3DView(name="gripper, block and goal", origin="/world"),
            rrb.Horizontal(
                rrb.StateTimelineView(name="behaviour", origin="/rollouts", contents=each(*states)),
                rrb.TimeSeriesView(name="action (dx, dy, dz, gripper)", origin="/rollouts", contents=each("action")),
            ),
            row_shares=[3, 2],
        )
    elif env == "mario-1-1":  # images of the first recorded episode (r0); figures of every one
        scene = rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(name="r0 screen", origin="/rollouts/r0/screen"),
                rrb.Spatial2DView(name="r0 frames the agent saw", origin="/rollouts/r0/frames"),
                column_shares=[1, 1],
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(name="x position", origin="/rollouts", contents=each("x_pos")),
                rrb.TimeSeriesView(name="progress", origin="/rollouts", contents=each("progress")),
                rrb.TimeSeriesView(name="extrinsic and intrinsic reward", origin="/rollouts", contents=each("reward_ext", "reward_int")),
            ),
            row_shares=[3, 2],
        )
    else:
        scene = rrb.TimeSeriesView(name="rollouts", origin="/rollouts")
    return rrb.Blueprint(
        rrb.Horizontal(curves, scene, column_shares=[2, 3]), rrb.TimePanel(timeline="episode" if slots == 0 else "rollout_frame")
    )
