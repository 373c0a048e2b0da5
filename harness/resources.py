"""What a run reserves while it runs (CPUs and a GPU share), from its plugin's `Algorithm.resources`.

The local pool packs runs so that the CPUs they reserve never exceed its cores, Ray asks for exactly
these per task, and `rrlbench estimate` simulates that scheduling.
"""

from __future__ import annotations

from typing import Any

from harness import registry
from harness.errors import InputError
from harness.plugin import Resources
from harness.registry import Registry
from harness.resolve import resolve_config
from harness.spec import RunSpec

DEFAULT = Resources(cpus=1, gpus=1.0)  # a plugin that declares nothing: its own process, and the GPU under cuda


def reserved(spec: RunSpec, device: str = "cpu", reg: Registry | None = None) -> Resources:
    """The CPUs and GPUs `spec` (a run spec, best resolved) holds while it runs with `device`: the plugin's
    declaration for the spec's config (with its env family's defaults), its GPU share only under cuda."""
    reg = reg if reg is not None else registry.load()
    algo = reg.algorithm(spec.algorithm)
    want = DEFAULT
    if algo.resources is not None:
        config = resolve_config(algo, dict(spec.config), spec.env)
        try:
            want = algo.resources(spec, config)
        except ValueError as exc:  # a Resources the plugin built out of range
            raise InputError(f"plugin {algo.name!r} declares resources the harness cannot use ({exc})") from None
        if not isinstance(want, Resources):
            raise InputError(f"plugin {algo.name!r} declares its resources as {want!r}, not a harness.plugin.Resources")
    return Resources(want.cpus, want.gpus if device == "cuda" else 0.0)


def workers_of(config: Any) -> int:
    """The processes that step envs in parallel in a run of `config` (a config object or the dict a spec
    keeps): its `workers` (Hogwild), else 1. A run's CPU time per worker and an estimate's pace read this."""
    value = config.get("workers") if isinstance(config, dict) else getattr(config, "workers", None)
    return value if isinstance(value, int) and not isinstance(value, bool) and value >= 1 else 1
