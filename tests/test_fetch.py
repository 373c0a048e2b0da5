"""The fetch-pick-place family on the real Gymnasium-Robotics env."""

import numpy as np
import pytest

from harness.envs import fetch
from harness.plugin import eval_seed, train_seed


@pytest.fixture(scope="module")
def env():
    e = fetch.make_env("sparse")
    yield e
    e.close()


def test_policy_input_is_observation_then_goal(env):
    obs, _ = env.reset(seed=0)
    x = fetch.policy_input(obs)
    assert x.shape == (fetch.OBS_DIM,) and x.dtype == np.float32
    np.testing.assert_allclose(x[-3:], obs["desired_goal"], rtol=1e-6)


def test_expert_succeeds_on_real_episodes_and_walks_the_phases(env):
    for i in range(10):
        obs, _ = env.reset(seed=eval_seed(0, i))
        controller = fetch.expert()
        controller.reset(obs)
        phases, info, done = [], {}, False
        while not done:
            action = controller.act(obs)
            phases.append(controller.tracker.phase)
            assert np.all(np.abs(action) <= 1.0)
            obs, _, term, trunc, info = env.step(action)
            done = term or trunc
        assert info["is_success"] == 1.0
        assert phases == sorted(phases)  # monotone
        assert phases[0] == fetch.Phase.APPROACH and phases[-1] == fetch.Phase.HOLD
        assert {fetch.Phase.MANIPULATE, fetch.Phase.RETRACT} <= set(phases)


def test_random_rarely_succeeds(env):
    rng = np.random.default_rng(0)
    wins = sum(fetch.rollout(env, fetch.RandomController(rng), eval_seed(0, i)).success for i in range(20))
    assert wins <= 3


def test_phase_exit_conditions():
    obs = {"observation": np.zeros(25), "desired_goal": np.zeros(3)}
    obs["observation"][6:9] = [0.0, 0.0, -0.03]  # gripper exactly 3 cm above the block
    assert fetch.phase_done(fetch.Phase.APPROACH, obs)
    assert not fetch.phase_done(fetch.Phase.MANIPULATE, obs)
    obs["observation"][6:9] = [0.001, 0.0, 0.0]
    assert fetch.phase_done(fetch.Phase.MANIPULATE, obs)
    tracker = fetch.PhaseTracker()
    obs["observation"][3:6] = [1.0, 1.0, 1.0]  # block far from the goal
    assert tracker.update(obs) == fetch.Phase.APPROACH  # gripper is at the block, not above it
    obs["observation"][6:9] = [0.0, 0.0, -0.03]
    assert tracker.update(obs) == fetch.Phase.MANIPULATE
    obs["observation"][6:9] = [0.001, 0.0, 0.0]
    obs["desired_goal"][:] = [1.0, 1.0, 1.005]  # block already at the goal
    assert tracker.update(obs) == fetch.Phase.HOLD  # manipulate and retract end on one step
    obs["observation"][6:9] = [0.5, 0.5, 0.5]
    assert tracker.update(obs) == fetch.Phase.HOLD  # never goes back
    assert not fetch.phase_done(fetch.Phase.HOLD, obs)


def test_phase_norm_is_numpys_bit_for_bit():
    rng = np.random.default_rng(0)
    for v in [*rng.normal(scale=0.05, size=(200, 3)), np.zeros(3), np.array([1e-300, 0.0, -1e-300])]:
        assert fetch._norm(v).tobytes() == np.linalg.norm(v).tobytes()


def test_expert_label_is_clipped_gain_times_error():
    obs = {"observation": np.zeros(25), "desired_goal": np.array([1.0, 0.0, 0.0])}
    obs["observation"][6:9] = [0.1, -0.01, 0.0]
    np.testing.assert_allclose(fetch.expert_label(fetch.Phase.APPROACH, obs), [0.6, -0.06, 0.18], rtol=1e-6)
    np.testing.assert_allclose(fetch.expert_label(fetch.Phase.RETRACT, obs), [1.0, 0.0, 0.0])


def test_train_and_eval_seeds_are_disjoint():
    train = {train_seed(s, i) for s in range(3) for i in range(1000)}
    evals = {eval_seed(s, i) for s in range(3) for i in range(1000)}
    assert not train & evals
    assert len(train) == len(evals) == 3000


def _same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_lean_step_is_bit_identical_to_the_stock_env():
    """fetch_utils' cached lookups and lean step: the same observations, rewards and infos, bit for bit
    and dtype for dtype, as the stock Gymnasium-Robotics env, over expert and random episodes (both
    reward settings; float32 actions as the controllers give them, float64 as a caller may)."""
    import gymnasium as gym

    for reward in ("sparse", "dense"):
        fast = fetch.make_env(reward)
        stock = gym.make(fetch.ENV_IDS[reward], max_episode_steps=fetch.EPISODE_STEPS)
        assert type(fast.unwrapped._utils).__name__ == "CachedMujocoUtils"
        assert type(fast.unwrapped.step.__self__).__name__ == "LeanStep"
        rng = np.random.default_rng(1)
        for i in range(6):
            obs_f, _ = fast.reset(seed=eval_seed(0, i))
            obs_s, _ = stock.reset(seed=eval_seed(0, i))
            controller = fetch.expert() if i % 2 == 0 else fetch.RandomController(rng)
            controller.reset(obs_f)
            done = False
            while not done:
                assert list(obs_f) == list(obs_s) and all(_same_bits(obs_f[k], obs_s[k]) for k in obs_s)
                action = controller.act(obs_f)
                if i >= 4:
                    action = 1.5 * action.astype(np.float64)  # outside the box too: clipped alike
                obs_f, r_f, term, trunc, info_f = fast.step(action)
                obs_s, r_s, term_s, trunc_s, info_s = stock.step(action)
                assert _same_bits(r_f, r_s) and type(r_f) is type(r_s), (r_f, r_s)
                assert list(info_f) == list(info_s) and _same_bits(info_f["is_success"], info_s["is_success"])
                assert (term, trunc) == (term_s, trunc_s)
                done = term or trunc
        fast.close()
        stock.close()


def test_one_matrix_mat2euler_matches_the_library_bit_for_bit():
    """fetch_utils.mat2euler against gymnasium-robotics' batched one, both branches (a gimbal lock, cy = 0)."""
    from gymnasium_robotics.utils import rotations
    from scipy.spatial.transform import Rotation

    from harness.envs.fetch_utils import mat2euler

    mats = list(Rotation.random(200, random_state=0).as_matrix())
    mats += [Rotation.from_euler("xyz", [0.3, np.pi / 2, -0.2]).as_matrix(), np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])]
    for mat in mats:
        assert _same_bits(mat2euler(mat), rotations.mat2euler(mat))
