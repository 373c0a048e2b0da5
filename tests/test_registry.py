import pytest

from harness import registry
from harness.errors import InputError
from harness.plugin import Algorithm


def test_builtin_plugins_come_through_entry_points():
    reg = registry.load()
    assert {"expert", "random"} <= set(reg.algorithms)
    assert isinstance(reg.algorithm("expert"), Algorithm)
    assert reg.algorithm("expert").envs["fetch-pick-place"] == ("sparse", "dense")


def test_test_only_entry_point_plugin_is_first_class(test_plugins):
    reg = registry.load()
    assert reg.algorithm("counter").description == "test-only: no simulator"
    assert "flaky" in reg.algorithms


def test_broken_plugin_is_reported_not_fatal(test_plugins):
    reg = registry.load()
    assert "broken" in reg.broken and "ModuleNotFoundError" in reg.broken["broken"]
    with pytest.raises(InputError, match="failed to load"):
        reg.algorithm("broken")


def test_unknown_names_list_the_known_ones():
    reg = registry.load()
    with pytest.raises(InputError, match=r"unknown algorithm 'nope'; known algorithms: .*expert.*random"):
        reg.algorithm("nope")
    with pytest.raises(
        InputError,
        match=r"unknown env 'moon'; known envs: cartpole, fetch-pick-place, fetch-push, fetch-reach, "
        "frozen-lake, mario-1-1, mountain-car",
    ):
        reg.env("moon")
