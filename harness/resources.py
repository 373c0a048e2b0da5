"""What a run reserves while it runs (CPUs and a GPU share), from its plugin's `Algorithm.resources`.

The local pool packs runs so that the CPUs they reserve never exceed its cores, Ray asks for exactly
these per task, and `rrlbench estimate` simulates that scheduling.
"""

from __future__ import annotations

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
