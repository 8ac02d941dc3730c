"""bee_sitl/learning/memory.py: the kept rollout buffer gives SB3's samples, allocation-free."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer

from bee_sitl.learning.memory import KeptRolloutBuffer, keep_freed_memory

OBS = spaces.Box(-1, 1, (3, 4, 5), np.float32)
ACT = spaces.Box(-1, 1, (2,), np.float32)


def fill(buf: RolloutBuffer, envs: int, seed: int) -> list[list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    buf.reset()
    for _ in range(buf.buffer_size):
        buf.add(rng.random((envs, 3, 4, 5)).astype(np.float32), rng.random((envs, 2)),
                rng.random(envs), rng.random(envs) > 0.7, torch.tensor(rng.random(envs)),
                torch.tensor(rng.random(envs)))
    buf.compute_returns_and_advantage(torch.tensor(rng.random(envs)), np.zeros(envs))
    np.random.seed(5)  # the minibatch permutation
    return [[t.numpy().copy() for t in batch] for batch in buf.get(4)]


@pytest.mark.parametrize("envs", [1, 3])
def test_kept_buffer_samples_what_sb3_samples_and_keeps_its_arrays(envs: int) -> None:
    sb3 = RolloutBuffer(7, OBS, ACT, "cpu", 0.95, 0.99, envs)
    kept = KeptRolloutBuffer(7, OBS, ACT, "cpu", 0.95, 0.99, envs)
    steps = dict(kept._steps)
    for rollout in range(3):  # reset, refill and flatten again: same as a fresh SB3 buffer
        want, got = fill(sb3, envs, rollout), fill(kept, envs, rollout)
        assert len(want) == len(got) == -(-7 * envs // 4)
        for w, g in zip(want, got, strict=True):
            for a, b in zip(w, g, strict=True):
                np.testing.assert_array_equal(a, b)
    assert all(kept._steps[k] is v for k, v in steps.items())  # never re-allocated
    assert kept.observations is kept._flat["observations"]  # flattened into its kept array


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_keep_freed_memory_takes_on_glibc() -> None:
    assert keep_freed_memory() is True
