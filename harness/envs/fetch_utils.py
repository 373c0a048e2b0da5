"""Gymnasium-Robotics' `mujoco_utils` for one Fetch model, with its name and type lookups done once.

The stock helpers look every joint and weld up by name and compare pybind11 enums on every step;
in mujoco 3.11 those comparisons cost microseconds each, so `robot_get_obs` alone took ~0.5 ms of
a ~2 ms env step (profile in results/BENCH.md). These versions read the same arrays at addresses
found once per model and return bit-identical values (tests/test_fetch.py compares them with the
stock env step by step). Everything else is the library's own module, unchanged.
"""

from __future__ import annotations

import types
from typing import Any

import mujoco
import numpy as np

_ONE_DOF = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)


class CachedMujocoUtils(types.SimpleNamespace):
    """Stands in for the `mujoco_utils` module on one env (`env.unwrapped._utils`)."""

    def __init__(self, model: mujoco.MjModel, joint_names: tuple[str, ...]) -> None:
        # Imported here, after fetch._register has imported gymnasium_robotics quietly.
        from gymnasium_robotics.utils import mujoco_utils

        super().__init__()
        self._module = mujoco_utils
        self._model = model
        robot = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in joint_names if n.startswith("robot")]
        if not robot or any(int(model.jnt_type[j]) not in {int(t) for t in _ONE_DOF} for j in robot):
            raise ValueError("cached lookups expect the Fetch robot's hinge and slide joints only")
        self._qpos_idx = np.array([model.jnt_qposadr[j] for j in robot])
        self._qvel_idx = np.array([model.jnt_dofadr[j] for j in robot])
        self._welds = [
            (int(model.body_mocapid[a]), int(b)) if model.body_mocapid[a] != -1 else (int(model.body_mocapid[b]), int(a))
            for t, a, b in zip(model.eq_type, model.eq_obj1id, model.eq_obj2id, strict=True)
            if int(t) == int(mujoco.mjtEq.mjEQ_WELD)
        ]

    def __getattr__(self, name: str) -> Any:  # only called for what this class does not define
        return getattr(self.__dict__["_module"], name)

    def _check(self, model: mujoco.MjModel) -> None:
        if model is not self._model:
            raise ValueError("cached lookups used with another model than the one they were built for")

    def robot_get_obs(self, model: mujoco.MjModel, data: mujoco.MjData, joint_names: Any) -> tuple[np.ndarray, np.ndarray]:
        """The robot joints' qpos and qvel, as `mujoco_utils.robot_get_obs` returns them."""
        self._check(model)
        return data.qpos[self._qpos_idx], data.qvel[self._qvel_idx]

    def mocap_set_action(self, model: mujoco.MjModel, data: mujoco.MjData, action: np.ndarray) -> None:
        """Move each mocap body to its welded body, then by the action's delta (`mujoco_utils.mocap_set_action`)."""
        self._check(model)
        if model.nmocap == 0:
            return
        action = action[: model.nmocap * 7].reshape(model.nmocap, 7)
        for mocap, body in self._welds:
            data.mocap_pos[mocap][:] = data.xpos[body]
            data.mocap_quat[mocap][:] = data.xquat[body]
        data.mocap_pos[:] = data.mocap_pos + action[:, :3]
        data.mocap_quat[:] = data.mocap_quat + action[:, 3:]


def install(env: Any) -> None:
    """Give a Gymnasium-Robotics mujoco Fetch env the cached lookups."""
    base = env.unwrapped
    base._utils = CachedMujocoUtils(base.model, tuple(base._model_names.joint_names))
