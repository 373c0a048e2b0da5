"""The mario-1-1 family on the real NES emulator: preprocessing and what each reward setting pays."""

import numpy as np
import pytest

from harness.envs import mario

RUN_AND_JUMP = 4  # right + A + B
RUN = 3  # right + B


def scripted(n: int) -> int:
    """Jump-run for 6 agent steps, run for 2: this clears 1-1's first enemies and pipes (~46%)."""
    return RUN_AND_JUMP if n % 8 < 6 else RUN


def play(reward: str, policy=scripted, limit: int = 2000) -> tuple[list[float], list[dict]]:
    env = mario.make_env(reward)
    _, info = env.reset(seed=0)
    rewards, infos, n, done = [], [info], 0, False
    while not done and n < limit:
        _, r, term, trunc, info = env.step(policy(n))
        rewards.append(float(r))
        infos.append(info)
        n, done = n + 1, term or trunc
    env.close()
    return rewards, infos


@pytest.fixture(scope="module")
def episodes() -> dict[str, tuple[list[float], list[dict]]]:
    """The same scripted input under each setting (the emulator is deterministic)."""
    return {reward: play(reward) for reward in mario.REWARDS}


def test_observation_is_stacked_grey_84():
    env = mario.make_env("dense")
    obs, info = env.reset(seed=0)
    assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8
    assert info["x_pos"] == mario.START_X and info["progress"] == 0.0
    assert mario.screen(env).shape == (240, 256, 3)
    env.close()


def test_same_input_same_trajectory_and_progress_in_every_setting(episodes):
    x = {reward: [i["x_pos"] for i in infos] for reward, (_, infos) in episodes.items()}
    assert x["dense"] == x["sparse"] == x["none"]
    _, infos = episodes["dense"]
    best = max(i["progress_max"] for i in infos)
    assert 0.3 < best < 1.0  # the script gets well past the first pipes, not to the flag
    assert [i["progress_max"] for i in infos] == sorted(i["progress_max"] for i in infos)
    expected = np.clip((max(i["x_pos"] for i in infos) - 40) / (3266 - 40), 0, 1)
    assert best == pytest.approx(expected)


def test_dense_pays_the_clipped_scaled_emulator_reward(episodes):
    rewards, infos = episodes["dense"]
    emulator = np.array([i["emulator_reward"] for i in infos[1:]])
    np.testing.assert_allclose(rewards, np.clip(emulator, -15, 15) / 15)
    assert max(rewards) > 0 and min(rewards) >= -1.0
    assert sum(rewards) > 10  # moving right pays


def test_dense_death_is_a_clipped_penalty():
    rewards, infos = play("dense", policy=lambda n: 1)  # walk right into the first goomba
    assert infos[-1]["progress_max"] < 0.1
    assert rewards[-1] == -1.0  # -25 from the emulator, clipped to -15, scaled


def test_sparse_pays_one_per_new_tenth_of_the_level(episodes):
    rewards, infos = episodes["sparse"]
    assert set(rewards) <= {0.0, 1.0, 2.0}
    assert sum(rewards) == int(max(i["progress_max"] for i in infos) * 10)
    for r, before, after in zip(rewards, infos, infos[1:], strict=False):
        assert r == int(after["progress_max"] * 10) - int(before["progress_max"] * 10)


def test_sparse_pays_nothing_for_walking_back_and_forth():
    rewards, infos = play("sparse", policy=lambda n: 1 if (n // 15) % 2 == 0 else 6, limit=120)
    assert max(i["progress_max"] for i in infos) < 0.1 and sum(rewards) == 0


def test_none_pays_nothing(episodes):
    rewards, _ = episodes["none"]
    assert rewards and all(r == 0.0 for r in rewards)


def test_a_stalled_episode_is_truncated():
    env = mario.make_env("none", mario.Preprocess(stall_steps=20))
    env.reset(seed=0)
    n, done, trunc = 0, False, False
    while not done:
        _, _, term, trunc, _ = env.step(0)  # stand still
        n, done = n + 1, term or trunc
    assert trunc and n == 20
    env.close()


def test_unknown_reward_is_refused():
    with pytest.raises(ValueError, match="no reward setting"):
        mario.make_env("dens")


def untimed(info: dict) -> dict:
    """info without the episode statistics' wall time."""
    return {**info, "episode": {k: v for k, v in info["episode"].items() if k != "t"}} if "episode" in info else info


def trace(env, policy, limit: int = 400) -> list:
    obs, info = env.reset(seed=0)
    steps, n, done = [(obs, untimed(info))], 0, False
    while not done and n < limit:
        obs, r, term, trunc, info = env.step(policy(n))
        steps.append((obs, r, untimed(info)))
        n, done = n + 1, term or trunc
    return steps + [np.asarray(env.unwrapped.ram)]


def test_live_ram_steps_exactly_like_the_packages_ram_copy():
    """mario_ram reads the emulator's RAM where it is read: the same observations, rewards and info
    as the package's own proxy (refreshed after every frame). One emulator instance, both proxies in
    turn, each episode from the same restored start state (a second emulator in the same process
    starts differently: cynes' instances are not independent at power-on)."""
    from gymnasium_mariobros.nes_env import _RAMProxy

    env = mario.make_env("dense")
    assert type(env.unwrapped._ram_proxy).__name__ == "LiveRAM"
    policies = (scripted, lambda n: (n * 7919) % 7)
    live = [trace(env, p) for p in policies]
    env.unwrapped._ram_proxy = _RAMProxy(env.unwrapped._nes)
    env.unwrapped._ram_proxy.sync_from_emulator()
    stock = [trace(env, p) for p in policies]
    for a, b in zip(live, stock, strict=True):
        assert len(a) == len(b) > 30
        for x, y in zip(a, b, strict=True):
            if isinstance(x, np.ndarray):
                assert np.array_equal(x, y)
            else:
                assert np.array_equal(x[0], y[0]) and x[1:] == y[1:]
    env.close()


def test_grey_through_the_table_is_gymnasiums_grey_bit_for_bit():
    """mario.Grey looks every pixel up in a table of gymnasium's own float64 grey: the same stacked
    observations as with GrayscaleObservation in its place, on real frames of two episodes (one
    emulator, each episode from the restored start state), and on 2^16 random colours."""
    import gymnasium as gym

    env = mario.make_env("dense")
    outer = env
    while not isinstance(outer.env, mario.Grey):
        outer = outer.env
    grey, policies = outer.env, (scripted, lambda n: (n * 7919) % 7)
    ours = [trace(env, p) for p in policies]
    outer.env = gym.wrappers.GrayscaleObservation(grey.env)
    stock = [trace(env, p) for p in policies]
    for a, b in zip(ours, stock, strict=True):
        assert len(a) == len(b) > 30
        for x, y in zip(a[:-1], b[:-1], strict=True):
            assert x[0].dtype == y[0].dtype == np.uint8 and np.array_equal(x[0], y[0])
    env.close()
    colours = np.random.default_rng(0).integers(0, 256, (1 << 16, 1, 3), dtype=np.uint8)
    assert np.array_equal(grey.observation(colours), outer.env.func(colours))


def test_every_emulator_starts_from_the_same_state():
    """Envs alive together, and one made after they closed, reset to the same emulator state and
    play the same inputs identically (cynes' own boot differs between instances: mario_start.py)."""
    from harness.envs import mario_start

    assert mario_start.start_state() is not None  # made with the installed package versions
    first, second = mario.make_env("dense"), mario.make_env("dense")
    traces = [trace(first, scripted), trace(second, scripted)]
    first.close()
    second.close()
    third = mario.make_env("dense")
    traces.append(trace(third, scripted))
    third.close()
    for other in traces[1:]:
        assert len(other) == len(traces[0])
        for x, y in zip(traces[0], other, strict=True):
            if isinstance(x, np.ndarray):
                assert np.array_equal(x, y)
            else:
                assert np.array_equal(x[0], y[0]) and x[1:] == y[1:]
    assert traces[0][0][1]["time"] == 400
