"""One fixed start state for every Super Mario Bros 1-1 emulator, whatever the process did before.

gymnasium-mariobros boots the cynes emulator past the start screen and saves the result as the
state every reset restores. That boot is not a function of the ROM alone: envs made one after
another in one process start 1-1 with the timer at 400 or 399, and 68 bytes of the 13,574-byte
saved state differ, depending on what the process allocated before (uninitialised state inside the
emulator; zeroing the RAM and a soft reset do not remove it). From the same saved state every
instance plays identically, so each env restores the state in `mario_start.npz` instead: the
package's own boot, as the first emulator of a fresh interpreter reaches it.

Regenerate (after a gymnasium-mariobros or cynes upgrade): `python -m harness.envs.mario_start`.
"""

from __future__ import annotations

import functools
import warnings
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np

ENV_ID = "SuperMarioBros-1-1-v0"  # the gymnasium-mariobros env whose start state this is (harness/envs/mario.py makes it)
STATE = Path(__file__).with_name("mario_start.npz")
PACKAGES = ("gymnasium-mariobros", "cynes")


def installed() -> dict[str, str]:
    return {p: version(p) for p in PACKAGES}


@functools.cache
def start_state() -> np.ndarray | None:
    """The committed state, or None (with a warning) where it was made with other package versions."""
    with np.load(STATE) as data:
        made_with = {p: str(data[p]) for p in PACKAGES}
        state = data["state"]
    if made_with != installed():
        warnings.warn(
            f"{STATE.name} was made with {made_with}, this is {installed()}: Mario envs keep their own boot "
            "state (runs may then depend on the process's history); regenerate it: python -m harness.envs.mario_start",
            stacklevel=2,
        )
        return None
    return state


def install(env: Any) -> None:
    """Make every reset of this gymnasium-mariobros env restore the fixed start state."""
    state = start_state()
    if state is not None:
        env.unwrapped._backup_data = state.copy()


def main() -> None:
    """Write mario_start.npz from the first emulator this (fresh) interpreter boots."""
    import gymnasium as gym
    import gymnasium_mariobros  # noqa: F401  (registers the ids)

    env = gym.make(ENV_ID, disable_env_checker=True)
    state = np.asarray(env.unwrapped._backup_data)  # type: ignore[attr-defined]  # gymnasium-mariobros' env
    np.savez(STATE, state=state, **installed())  # type: ignore[arg-type]  # strings saved as 0-d arrays
    print(f"wrote {STATE} ({state.size} bytes of emulator state; {installed()})")


if __name__ == "__main__":
    main()
