"""Keep freed memory in the process, so training does not pay the kernel for it every epoch.

A PPO epoch allocates and frees the same large arrays over and over: the rollout buffer
(59 MB for the paper's 1024 observations, 118 MB for the robust recipe's 2048), its flattened
copy, every minibatch's observations (3.7-15 MB) and the network's activations. glibc serves
anything over 128 KiB with a fresh mmap and unmaps it on free, so each of those is page-faulted
in again, and on a virtual machine a first touch is slow: measured here it more than doubled
the robust recipe's update (``benchmarks/train.py``). Two remedies, both cheap:
``keep_freed_memory`` raises glibc's mmap and trim thresholds, so blocks up to 32 MiB are
reused from the heap; ``KeptRolloutBuffer`` allocates its arrays (and their flattened copies)
once and refills them.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from collections.abc import Generator
from typing import Any

import numpy as np
from stable_baselines3.common.buffers import RolloutBuffer

_M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 * 1024 * 1024  # the largest glibc accepts on 64-bit (HEAP_MAX_SIZE / 2)
TRIM_THRESHOLD = 1024 * 1024 * 1024  # keep up to 1 GiB of freed heap before giving it back

_FLATTENED = ("observations", "actions", "values", "log_probs", "advantages", "returns")


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process; False where there is no
    glibc (macOS, musl), which then keeps its allocator's own behaviour."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and \
        bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))


class KeptRolloutBuffer(RolloutBuffer):
    """SB3's RolloutBuffer with its arrays allocated once: ``reset`` zeroes them in place and
    ``get`` flattens (n_steps, n_envs, ...) into kept arrays instead of new ones. Same samples
    as SB3's for the same random state."""

    _steps: dict[str, np.ndarray]
    _flat: dict[str, np.ndarray]

    def reset(self) -> None:
        if not hasattr(self, "_steps"):
            super().reset()
            names = (*_FLATTENED, "rewards", "episode_starts")
            self._steps = {n: self.__dict__[n] for n in names}
            self._flat = {n: np.empty(self._flat_shape(self._steps[n]), self._steps[n].dtype)
                          for n in _FLATTENED}
            return
        for name, arr in self._steps.items():
            arr.fill(0)
            self.__dict__[name] = arr
        self.generator_ready = False
        self.pos, self.full = 0, False

    @staticmethod
    def _padded(arr: np.ndarray) -> tuple[int, ...]:
        """(n_steps, n_envs, ...) with a trailing 1 for per-step scalars, as SB3 flattens."""
        return arr.shape if arr.ndim >= 3 else (*arr.shape, 1)

    @classmethod
    def _flat_shape(cls, arr: np.ndarray) -> tuple[int, ...]:
        shape = cls._padded(arr)
        return (shape[0] * shape[1], *shape[2:])

    def get(self, batch_size: int | None = None) -> Generator[Any, None, None]:
        if not self.generator_ready:
            for name in _FLATTENED:
                src, dst = self.__dict__[name], self._flat[name]  # returns is SB3's new array
                shape = self._padded(src)
                dst.reshape(shape[1], shape[0], *shape[2:])[:] = \
                    src.reshape(shape).swapaxes(0, 1)
                self.__dict__[name] = dst
            self.generator_ready = True
        yield from super().get(batch_size)
