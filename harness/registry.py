"""Finds algorithms through the `rrlbench.algorithms` entry-point group, and env families.

Our own plugins are declared in our pyproject.toml exactly as a third-party package would declare
its own, so every plugin takes the same path in.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from importlib.metadata import entry_points

from harness.envs import FAMILIES, EnvFamily
from harness.errors import InputError
from harness.plugin import Algorithm

GROUP = "rrlbench.algorithms"
NAME = re.compile(r"^[a-z0-9][a-z0-9._-]*$")  # names become parts of run-folder names


@dataclass(frozen=True)
class Registry:
    algorithms: dict[str, Algorithm]
    broken: dict[str, str]  # plugin name -> why it failed to load

    def algorithm(self, name: str) -> Algorithm:
        if name in self.algorithms:
            return self.algorithms[name]
        if name in self.broken:
            raise InputError(f"plugin {name!r} failed to load: {self.broken[name]}")
        raise InputError(f"unknown algorithm {name!r}; known algorithms: {', '.join(sorted(self.algorithms))}")

    def env(self, name: str) -> EnvFamily:
        if name not in FAMILIES:
            raise InputError(f"unknown env {name!r}; known envs: {', '.join(sorted(FAMILIES))}")
        return FAMILIES[name]


def load() -> Registry:
    """Load every plugin of the group; a plugin that fails to import is reported, not fatal."""
    algorithms: dict[str, Algorithm] = {}
    broken: dict[str, str] = {}
    for ep in entry_points(group=GROUP):
        if ep.name in algorithms:
            continue  # the same distribution seen twice on sys.path
        if not NAME.match(ep.name):
            broken[ep.name] = "its name is not lower-case letters, digits, '.', '_' and '-'"
            continue
        try:
            obj = ep.load()
        except Exception as exc:  # a third party's bug must not take the harness down
            broken[ep.name] = f"{type(exc).__name__}: {exc}"
            continue
        if not isinstance(obj, Algorithm):
            broken[ep.name] = f"{ep.value} is not a harness.plugin.Algorithm"
        elif obj.name != ep.name:
            broken[ep.name] = f"entry point {ep.name!r} names an algorithm called {obj.name!r}"
        elif unknown := sorted(set(obj.envs) - set(FAMILIES)):
            broken[ep.name] = f"declares unknown env families {unknown}"
        else:
            algorithms[ep.name] = obj
    return Registry(algorithms, broken)
