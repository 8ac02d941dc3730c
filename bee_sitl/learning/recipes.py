"""The two training recipes: what `bee-sitl train --recipe paper|robust` sets.

``paper`` is the paper's setting exactly (PAPER.md): one env, PPO n_steps 1024, batch 64,
10 epochs, constant learning rate, 100 epochs, the six paper tunnels in still air.

``robust`` is ours, for agents that fly tunnels they never saw, in wind: eight envs stepped
together (SB3's DummyVecEnv) so each update sees 2048 steps from many episodes; a larger
minibatch and fewer PPO epochs per rollout (a steadier update for the same compute); the
learning rate annealed linearly to zero (the last epochs stop swinging); half the episodes on
generated tunnels (``tunnels.pools``' training set, a wider distribution than the benchmark's:
width, column count, size, ellipticity, placement, baffles), half of those draws favouring the
tunnels each env has failed on most (prioritised level replay); a crosswind and gusts drawn per
episode through JSBSim's atmosphere. Validation adds generated tunnels of its own set.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from tunnels.pools import BENCHMARK_OPTIONS

# The paper's PPO settings (PAPER.md); n_steps is the epoch length divided by n_envs.
PAPER_PPO: dict[str, Any] = {
    "batch_size": 64, "n_epochs": 10, "learning_rate": 3e-4, "gamma": 0.99, "gae_lambda": 0.95,
    "clip_range": 0.2, "ent_coef": 0.0, "vf_coef": 0.5, "max_grad_norm": 0.5,
}

# The generator's options for the robust recipe's training tunnels: wider than the
# benchmark's (tunnels.pools.BENCHMARK_OPTIONS) on every axis. Validation tunnels are drawn
# like the benchmark's, from their own seeds.
ROBUST_POOL_OPTIONS: dict[str, Any] = {
    "width": (2.8, 8.0), "n_columns": (1, 5), "diameter": (0.5, 1.8), "ellipticity": 2.0,
    "n_baffles": (0, 2), "placement": (0.0, 1.0), "check_resolution": 0.1,
}


@dataclass(frozen=True)
class Recipe:
    name: str
    ppo: dict[str, Any]
    n_envs: int  # envs stepped together per rollout
    steps_per_epoch: int  # env steps per PPO rollout (all envs together)
    epochs: int
    anneal_lr: bool  # learning rate linear from ppo["learning_rate"] to 0 over the epochs
    validate_every: int  # epochs between validations (and best.zip candidates)
    validation_episodes: int  # per training tunnel, on its training spawns, at each validation
    pool: int = 0  # generated training tunnels (tunnels.pools' training set)
    pool_share: float = 0.0  # probability that an episode flies one of them
    pool_replay: float = 0.0  # share of those draws that favour the ones failed most
    validation_pool: int = 0  # generated validation tunnels, one episode each
    pool_options: dict[str, Any] = field(default_factory=dict)
    validation_options: dict[str, Any] = field(default_factory=dict)
    wind: dict[str, Any] | None = None  # BeeTunnelEnv's wind option while training
    frame_stack: int = 1  # camera frames in the observation, newest first


RECIPES: dict[str, Recipe] = {
    "paper": Recipe(name="paper", ppo=dict(PAPER_PPO), n_envs=1, steps_per_epoch=1024,
                    epochs=100, anneal_lr=False, validate_every=1, validation_episodes=4),
    "robust": Recipe(
        name="robust",
        ppo={**PAPER_PPO, "batch_size": 256, "n_epochs": 4},
        n_envs=8, steps_per_epoch=2048, epochs=100, anneal_lr=True, validate_every=10,
        validation_episodes=4, pool=192, pool_share=0.6, pool_replay=0.5, validation_pool=36,
        pool_options=dict(ROBUST_POOL_OPTIONS), validation_options=dict(BENCHMARK_OPTIONS),
        wind={"east": [-1.5, 1.5], "gust": [0.0, 0.6]}),
}
