"""Gymnasium-Robotics' per-step code for the mujoco Fetch env, with its lookups done once and its Python cut.

The stock helpers look every joint, site and weld up by name and compare pybind11 enums on every step;
in mujoco 3.11 those comparisons cost microseconds each, so `robot_get_obs` alone took ~0.5 ms of a
~2 ms env step (profile in results/BENCH.md). `CachedMujocoUtils` reads the same arrays at addresses
found once per model; `LeanStep` is the env's `step` and `_get_obs` (robot_env.py and fetch_env.py)
written out once with those addresses: the same operations on the same arrays in the same order, so
the observations, rewards and infos are bit-identical (tests/test_fetch.py compares them with the
stock env step by step). Everything else is the library's own code, unchanged.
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


class LeanStep:
    """`step` and `_get_obs` of one mujoco Fetch env with an object and a free two-finger gripper (PickAndPlace).

    It holds views of the env's MjData arrays (mj_resetData keeps their memory, so the views stay live)
    and two Jacobian buffers (mj_jacSite overwrites all of one); everything computed is the stock code's.
    """

    def __init__(self, base: Any, utils: CachedMujocoUtils) -> None:
        model, data = base.model, base.data
        if not base.has_object or base.block_gripper or model.nmocap != 1 or len(utils._welds) != 1 or model.nu != 2:
            raise ValueError("the lean step expects one mocap-driven gripper with two free fingers, and an object")
        self._base, self._model, self._data = base, model, data
        site = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)  # noqa: E731
        grip, self._object = site("robot0:grip"), site("object0")
        mocap, body = utils._welds[0]
        self._qpos, self._qvel, self._ctrl = data.qpos, data.qvel, data.ctrl
        self._grip_pos, self._object_pos = data.site_xpos[grip], data.site_xpos[self._object]
        self._object_xmat = data.site_xmat[self._object].reshape(3, 3)
        self._body_pos, self._body_quat = data.xpos[body], data.xquat[body]
        self._mocap_pos, self._mocap_quat = data.mocap_pos[mocap], data.mocap_quat[mocap]
        # ctrl_set_action: a position actuator's target is relative to its joint's qpos (-1: a torque one's is the action).
        self._actuators = [int(model.jnt_qposadr[model.actuator_trnid[i, 0]]) if model.actuator_biastype[i] != 0 else -1 for i in range(2)]
        self._qpos_idx, self._qvel_idx = utils._qpos_idx, utils._qvel_idx
        self._jacp, self._jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        self._grip = grip
        self._dt = base.n_substeps * model.opt.timestep
        self._low, self._high = base.action_space.low, base.action_space.high
        self._sparse = base.reward_type == "sparse"

    def get_obs(self) -> dict[str, np.ndarray]:
        """`BaseFetchEnv._get_obs` over `MujocoFetchEnv.generate_mujoco_observations`; the site
        velocities are `mujoco_utils.get_site_xvelp` / `_xvelr`: a site Jacobian times qvel."""
        model, data, dt, qvel, jacp, jacr = self._model, self._data, self._dt, self._qvel, self._jacp, self._jacr
        mujoco.mj_jacSite(model, data, jacp, None, self._grip)
        grip_velp = (jacp @ qvel) * dt
        mujoco.mj_jacSite(model, data, jacp, None, self._object)
        object_velp = (jacp @ qvel) * dt
        mujoco.mj_jacSite(model, data, None, jacr, self._object)
        object_velr = (jacr @ qvel) * dt
        object_velp -= grip_velp
        grip_pos, object_pos = self._grip_pos, self._object_pos
        robot_qpos, robot_qvel = self._qpos[self._qpos_idx], qvel[self._qvel_idx]
        object_rot = mat2euler(self._object_xmat)
        gripper_state, gripper_vel = robot_qpos[-2:], robot_qvel[-2:] * dt
        parts = (grip_pos, object_pos, object_pos - grip_pos, gripper_state, object_rot, object_velp, object_velr, grip_velp, gripper_vel)
        return {"observation": np.concatenate(parts), "achieved_goal": object_pos.copy(), "desired_goal": self._base.goal.copy()}

    def _set_action(self, action: np.ndarray) -> None:
        """`MujocoFetchEnv._set_action`: the clipped action's position delta (x 0.05) moves the mocap from its
        welded body, the fixed rotation (1, 0, 1, 0) is added to its quaternion, the gripper value drives each finger."""
        pos_ctrl = action[:3] * 0.05  # in the action's dtype, as the stock `pos_ctrl *= 0.05`
        gripper = float(action[3])  # exact, as the stock concatenation casts it to float64
        for i, qpos_adr in enumerate(self._actuators):
            self._ctrl[i] = gripper if qpos_adr < 0 else self._qpos[qpos_adr] + gripper
        self._mocap_pos[:] = self._body_pos + pos_ctrl.astype(np.float64)
        self._mocap_quat[:] = self._body_quat + _ROTATION

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], Any, bool, bool, dict[str, Any]]:
        """`BaseRobotEnv.step` (no human rendering, no step callback: the gripper is not blocked)."""
        if np.shape(action) != self._low.shape:
            raise ValueError("Action dimension mismatch")
        self._set_action(np.clip(action, self._low, self._high))
        mujoco.mj_step(self._model, self._data, nstep=self._base.n_substeps)
        obs = self.get_obs()
        diff = obs["achieved_goal"] - self._base.goal  # goal_distance: np.linalg.norm(a - b, axis=-1), written out
        d = np.sqrt(np.add.reduce((diff.conj() * diff).real, axis=(-1,)))
        threshold = self._base.distance_threshold
        info = {"is_success": (d < threshold).astype(np.float32)}
        reward = -(d > threshold).astype(np.float32) if self._sparse else -d
        return obs, reward, False, False, info


def mat2euler(mat: np.ndarray) -> np.ndarray:
    """`rotations.mat2euler` for one 3x3 rotation matrix: the same numpy scalar operations in the same
    order (so the same bits on any CPU), without the batched version's `np.where`, which computes both
    branches and costs more than the angles."""
    cy = np.sqrt(mat[2, 2] * mat[2, 2] + mat[1, 2] * mat[1, 2])
    euler = np.empty(3, dtype=np.float64)
    if cy > _EPS4:
        euler[2] = -np.arctan2(mat[0, 1], mat[0, 0])
        euler[1] = -np.arctan2(-mat[0, 2], cy)
        euler[0] = -np.arctan2(mat[1, 2], mat[2, 2])
    else:
        euler[2] = -np.arctan2(-mat[1, 0], mat[1, 1])
        euler[1] = -np.arctan2(-mat[0, 2], cy)
        euler[0] = 0.0
    return euler


_EPS4 = np.finfo(np.float64).eps * 4.0  # rotations._EPS4
_ROTATION = np.array([1.0, 0.0, 1.0, 0.0])  # the stock fixed end-effector rotation, a quaternion delta


def install(env: Any) -> None:
    """Give a Gymnasium-Robotics mujoco Fetch env the cached lookups and, where it renders nothing, the lean step."""
    base = env.unwrapped
    base._utils = CachedMujocoUtils(base.model, tuple(base._model_names.joint_names))
    if base.render_mode is None:
        lean = LeanStep(base, base._utils)
        base.step, base._get_obs = lean.step, lean.get_obs
