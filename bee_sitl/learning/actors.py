"""What flies: a checkpoint's deterministic policy or a hand-written flow law, behind one call.

``load_actor(spec)`` takes a checkpoint .zip (``bee-sitl train``'s) or a law spec
(``bee_sitl.laws``: ``bee-law[:NAME,K=V]`` or a law's .toml). The actor acts on a batch of
observations and the target velocities they are flown with (a law steers the target it
reads; a network ignores it) and carries the metadata of the env it must be flown in
(camera, frame stack, task), so ``eval``, ``fly``, ``scripts/sitl.py`` and ``analyse`` take
either.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bee_sitl.task import deterministic_action


@dataclass
class Actor:
    spec: str
    kind: str  # "checkpoint" or "law"
    net: Any  # MeanAction(obs) or a law(obs, target): an nn.Module in eval mode
    meta: dict[str, Any]

    @property
    def reads_target(self) -> bool:
        return self.kind == "law"

    def __call__(self, obs: np.ndarray, target: np.ndarray | None = None) -> np.ndarray:
        """Actions (B, 2) in [-1, 1] for observations (B, C, H, W) and targets (B, 2)."""
        if self.reads_target:
            if target is None:
                raise ValueError(f"{self.spec}: a flow law steers the target velocity; pass it")
            return deterministic_action(self.net, obs, target)
        return deterministic_action(self.net, obs)


def model_actor(model: Any, spec: str = "model", meta: dict[str, Any] | None = None) -> Actor:
    """An SB3 model's deterministic policy as an actor (one torch thread: many small batches,
    where threads only fight the envs for the cores)."""
    import torch

    from bee_sitl.learning.policy import MeanAction

    torch.set_num_threads(1)
    return Actor(spec, "checkpoint", MeanAction(model.policy).eval(), meta or {})


def load_actor(spec: str | Path) -> Actor:
    """The actor a checkpoint path or a law spec names; ValueError (one line) if neither."""
    from bee_sitl.laws import is_law_spec, law_meta, load_law
    from bee_sitl.learning.checkpoint import load_policy

    if is_law_spec(spec):
        import torch

        torch.set_num_threads(1)  # as for a network: small batches, threads only contend
        meta = law_meta(spec)
        return Actor(str(spec), "law", load_law(spec, meta["env"]["camera"]), meta)
    model, meta = load_policy(spec)
    return model_actor(model, str(spec), meta)
