"""What a run reserves (harness/resources.py, `Algorithm.resources`): the built-in plugins' declarations,
the default for a plugin that declares nothing, and one sentence for a declaration the harness cannot use."""

from __future__ import annotations

import dataclasses

import pytest

from harness import registry
from harness.errors import InputError
from harness.plugin import Resources
from harness.registry import Registry
from harness.resolve import resolve, resolve_config
from harness.resources import reserved, workers_of
from harness.spec import RunSpec


def spec(algorithm: str, env: str, config: dict | None = None, reg: Registry | None = None) -> RunSpec:
    reg = reg or registry.load()
    reward = reg.algorithm(algorithm).envs[env][0]
    return resolve(RunSpec(algorithm=algorithm, env=env, reward=reward, seed=0, config=config or {}), reg)[0]


@pytest.mark.parametrize(
    ("algorithm", "env", "config", "cpus"),
    [
        ("a3c", "cartpole", {"workers": 1}, 2),
        ("a3c", "mario-1-1", {"workers": 16}, 17),  # the thesis's Fig. 11 runs
        ("a3c-icm", "mountain-car", {"workers": 4}, 5),
        ("temporal-cortex", "fetch-pick-place", {"workers": 2}, 3),  # Hogwild too
    ],
)
def test_a_hogwild_run_reserves_its_workers_and_its_evaluating_process_and_the_gpu_under_cuda(algorithm, env, config, cpus):
    s = spec(algorithm, env, config)
    assert reserved(s) == Resources(cpus=cpus, gpus=0.0)
    assert reserved(s, "cuda") == Resources(cpus=cpus, gpus=1.0)


def test_a_hogwild_run_at_its_default_workers_reserves_them_too():
    s = spec("a3c", "cartpole")
    assert reserved(s).cpus == registry.load().algorithm("a3c").config().workers + 1


def test_a_runs_workers_read_the_same_from_its_config_object_and_from_the_dict_its_spec_keeps():
    reg = registry.load()
    a3c = resolve_config(reg.algorithm("a3c"), {"workers": 4})
    assert workers_of(a3c) == workers_of(dataclasses.asdict(a3c)) == 4
    ddpg = resolve_config(reg.algorithm("ddpg-her"), {})
    assert workers_of(ddpg) == workers_of(dataclasses.asdict(ddpg)) == 1  # no Hogwild: one process
    assert workers_of({"workers": True}) == workers_of({"workers": 0}) == workers_of({}) == 1  # not a count


@pytest.mark.parametrize(
    ("algorithm", "env"),
    [
        ("bc-e2e", "fetch-pick-place"),
        ("bc-separate-freeze", "fetch-pick-place"),
        ("ddpg-her", "fetch-reach"),
        ("random", "mario-1-1"),
        ("expert", "fetch-pick-place"),
    ],
)
def test_single_process_plugins_reserve_one_cpu_and_no_gpu_even_under_cuda(algorithm, env):
    s = spec(algorithm, env)
    assert reserved(s) == reserved(s, "cuda") == Resources(cpus=1, gpus=0.0)


def test_a_plugin_that_declares_nothing_reserves_one_cpu_and_the_gpu_under_cuda(test_plugins):
    reg = registry.load()
    assert reg.algorithm("counter").resources is None
    s = spec("counter", "fetch-pick-place", reg=reg)
    assert reserved(s, reg=reg) == Resources(1, 0.0)
    assert reserved(s, "cuda", reg=reg) == Resources(1, 1.0)


def test_an_unresolved_spec_gets_its_env_familys_defaults():
    reg = registry.load()
    raw = RunSpec(algorithm="a3c", env="cartpole", reward="dense", seed=0, config={"workers": 3})
    assert reserved(raw, reg=reg) == reserved(resolve(raw, reg)[0], reg=reg) == Resources(4)


@pytest.mark.parametrize(("cpus", "gpus"), [(0, 0.0), (1.5, 0.0), (True, 0.0), (1, -0.5), (1, 1.5)])
def test_resources_out_of_range_are_refused(cpus, gpus):
    with pytest.raises(ValueError):
        Resources(cpus, gpus)
    assert Resources(2, 0.25).gpus == 0.25 and Resources(1, 2).gpus == 2


def test_a_plugin_declaring_resources_the_harness_cannot_use_is_one_sentence():
    reg = registry.load()
    a3c = reg.algorithm("a3c")
    bad = {
        "a3c": dataclasses.replace(a3c, resources=lambda spec, config: Resources(cpus=0)),
        "random": dataclasses.replace(reg.algorithm("random"), resources=lambda spec, config: 3),
    }
    fake = Registry({**reg.algorithms, **bad}, {})
    with pytest.raises(InputError, match="plugin 'a3c' declares resources the harness cannot use"):
        reserved(spec("a3c", "cartpole"), reg=fake)
    with pytest.raises(InputError, match="plugin 'random' declares its resources as 3, not a harness.plugin.Resources"):
        reserved(spec("random", "cartpole"), reg=fake)


def test_ray_asks_for_the_reservation_and_refuses_a_run_no_node_can_take_before_any_starts():
    from harness.ray_executor import Cluster, check

    cluster = Cluster(nodes=((16, 0), (4, 0)), local=False, token="t")
    assert cluster.ask(Resources(17, 1.0)) == Resources(17, 1.0)
    check(cluster, {"a": Resources(16), "b": Resources(1)})
    with pytest.raises(InputError, match=r"^run big reserves 17 CPUs .*more than any node of the cluster has \(the largest: 16\)"):
        check(cluster, {"a": Resources(1), "big": Resources(17)})
    with pytest.raises(InputError, match=r"^run g reserves 1 GPU under --device cuda, but no node has one"):
        check(cluster, {"g": Resources(2, 1.0)})
    # A local instance of --workers CPUs: a bigger run asks for all of it (it runs alone), never refused.
    gpu = Cluster(nodes=((16, 0), (8, 1)), local=False, token="t")
    check(gpu, {"a": Resources(16), "g": Resources(8, 1.0)})
    with pytest.raises(InputError, match=r"^run g reserves 9 CPUs and 1 GPU under --device cuda, but no node has both$"):
        check(gpu, {"g": Resources(9, 1.0)})
    local = Cluster(nodes=((2, 0),), local=True, token="t")
    assert local.ask(Resources(17)) == Resources(2) and local.ask(Resources(1)) == Resources(1)
    check(local, {"big": Resources(17)})
