"""The fig12 sweep benchmark's count of env steps (tests/bench/sweep_steps.py) against every env step real runs
take: one smoke run of each fig12 algorithm, in this process, with Gymnasium's time limit (the outermost wrapper
every Fetch step passes) counting."""

from __future__ import annotations

import gymnasium as gym
import pytest
from bench.sweep_steps import env_steps_played

from harness import registry, runner
from harness.resolve import resolve
from harness.spec import load_experiment


@pytest.fixture
def counted(monkeypatch) -> list[int]:
    count = [0]
    step = gym.wrappers.TimeLimit.step

    def counting(self, action):
        count[0] += 1
        return step(self, action)

    monkeypatch.setattr(gym.wrappers.TimeLimit, "step", counting)
    return count


def test_env_steps_played_is_every_step_the_runs_take(tmp_path, counted):
    reg = registry.load()
    specs = [resolve(s, reg)[0] for s in load_experiment("fig12").runs("smoke", 1)]
    assert {s.algorithm for s in specs} >= {"bc-e2e", "ddpg-her", "bc-sequential", "bc-separate-freeze"}
    for spec in specs:
        runner.execute(spec, str(tmp_path))
    assert counted[0] > 0
    assert env_steps_played(tmp_path) == counted[0]
