"""The NES RAM of a gymnasium-mariobros env, read from the emulator where it is read.

The package keeps a Python copy of the 2 KB RAM and refreshes it byte by byte after every emulated
frame (`_RAMProxy.sync_from_emulator`): 15% of an A3C worker's time (profile in results/BENCH.md),
to serve the dozen addresses the reward and info read per frame. This proxy reads those addresses
from the emulator itself when they are asked for, and writes through to it: the emulator's memory
is the only copy, so every value is the one the stock proxy's fresh copy would hold
(tests/test_mario.py steps both side by side).
"""

from __future__ import annotations

from typing import Any

import numpy as np

RAM_SIZE = 0x800


class LiveRAM:
    """Stands in for `_RAMProxy` on one env (`env.unwrapped._ram_proxy`)."""

    def __init__(self, nes: Any) -> None:
        self._nes = nes

    def __getitem__(self, address: int | slice) -> Any:
        if isinstance(address, slice):
            return np.array([self._nes[i] for i in range(*address.indices(RAM_SIZE))], dtype=np.uint8)
        return int(self._nes[address])

    def __setitem__(self, address: int | slice, value: Any) -> None:
        if isinstance(address, slice):
            indices = range(*address.indices(RAM_SIZE))
            values = value if hasattr(value, "__iter__") else [value] * len(indices)
            for i, v in zip(indices, values, strict=False):
                self._nes[i] = int(v & 0xFF)
        else:
            self._nes[address] = int(value & 0xFF)

    def __len__(self) -> int:
        return RAM_SIZE

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        data = self[0:RAM_SIZE]
        return data.astype(dtype) if dtype is not None else data

    def sync_from_emulator(self) -> None:
        """Nothing to copy: reads go to the emulator."""


def install(env: Any) -> None:
    """Give a gymnasium-mariobros env the live RAM reads."""
    base = env.unwrapped
    base._ram_proxy = LiveRAM(base._nes)
