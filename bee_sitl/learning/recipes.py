"""The training recipes: what `bee-sitl train --recipe paper|robust|image` sets.

``paper`` is the paper's setting exactly (PAPER.md): one env, PPO n_steps 1024, batch 64,
10 epochs, constant learning rate, 100 epochs, the six paper tunnels in still air.

``robust`` is ours, for agents that fly tunnels they never saw, in wind: eight envs stepped
together (SB3's DummyVecEnv) so each update sees 2048 steps from many episodes; a larger
minibatch and fewer PPO epochs per rollout (a steadier update for the same compute); the
learning rate annealed linearly to zero (the last epochs stop swinging); 60 % of the episodes on
512 generated tunnels (``tunnels.pools``' training set, a wider distribution than the
benchmark's: width, column count, size, ellipticity, placement, baffles); half of the draws,
among those and among the six paper tunnels alike, favour the tunnels each env has failed on
most (prioritised level replay: the wide tunnel's big column is where agents crash most); a
crosswind and gusts drawn per episode through JSBSim's atmosphere; 130 epochs (each costs half
of what it did when the recipe had 100: ``bee_sitl.learning.memory``). Validation, every 10th
epoch from the 80th (the annealed rate's late epochs, where the best ones are), adds 64
generated tunnels of its own set and the training tunnels in a steady crosswind from either
side, and an epoch is only as good as the worst of the three. docs/experiment.md has what each
of these choices did (runs 1-10).

``image`` makes agents that fly on flow estimated from pictures (``CameraConfig(source=
"image")``): agent i starts from the shipped robust agent i and goes on with the robust
recipe's tunnels, wind and replay for 60 epochs, on image flow, at its learning rate annealed
to zero; validated (on image flow) every 5th epoch from the 20th. Starting from the
geometric agents rather than from scratch takes 60 epochs instead of 130, at a step that costs
several geometric ones (the picture and OpenCV's estimate; docs/image-flow.md, "Throughput");
the skills (centring, passing columns) carry over, what changes is the input
(docs/image-flow.md).

``field`` is the robust recipe for a real vehicle (docs/field.md): every episode draws an
action latency of 0-150 ms (jitter 10 ms), a share of lost frames up to 10 % and the
picture-based estimator's flow error at up to its measured size (``bee_sitl.sensing``); the
observation stacks two frames; each step close to a surface costs (``Task.clearance_cost``), so
slowing down through a tight gap pays; validation adds tunnels 1-6 at 100 ms latency.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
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


FIELD_EPOCHS = 480  # the field recipe's: four agents in 60 min on 2 cores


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
    validation_wind: tuple[float, ...] = ()  # steady crosswinds (east, m/s) validated too,
    # validation_episodes per training tunnel in each
    validate_from: int = 0  # no validation before this epoch (the last one always validates)
    frame_stack: int = 1  # camera frames in the observation, newest first
    start_from: str | None = None  # a shipped set (checkpoint.AGENT_SETS): agent i starts there
    flow_source: str | None = None  # the camera's flow source it trains on (None: the CLI's)
    sensing: dict[str, Any] | None = None  # BeeTunnelEnv's sensing option while training
    task: dict[str, Any] | None = None  # Task fields over the paper's (reward shaping)
    validation_latency: tuple[float, ...] = ()  # latencies (ms) validated too, like the wind

    def validates(self, epoch: int) -> bool:
        """Whether training validates after this epoch (1-based): every ``validate_every``th
        from ``validate_from`` on, and always the last."""
        return (epoch % self.validate_every == 0 and epoch >= self.validate_from) \
            or epoch == self.epochs


RECIPES: dict[str, Recipe] = {
    "paper": Recipe(name="paper", ppo=dict(PAPER_PPO), n_envs=1, steps_per_epoch=1024,
                    epochs=100, anneal_lr=False, validate_every=1, validation_episodes=4),
    "robust": Recipe(
        name="robust",
        ppo={**PAPER_PPO, "batch_size": 256, "n_epochs": 4},
        n_envs=8, steps_per_epoch=2048, epochs=130, anneal_lr=True, validate_every=10,
        validate_from=80, validation_episodes=4, pool=512, pool_share=0.6, pool_replay=0.5,
        validation_pool=64,
        pool_options=dict(ROBUST_POOL_OPTIONS), validation_options=dict(BENCHMARK_OPTIONS),
        wind={"east": [-1.5, 1.5], "gust": [0.0, 0.6]}, validation_wind=(1.0, -1.0)),
}
# the robust recipe on flow from pictures, going on from its shipped agents
RECIPES["image"] = replace(RECIPES["robust"], name="image", epochs=60, validate_every=5,
                           validate_from=20, start_from="robust", flow_source="image")
# the robust recipe for a real vehicle: latency, jitter, lost frames and the estimator's flow
# error drawn per episode; two frames stacked (the change of the flow: looming, and what the
# vehicle does with an action it sent earlier); a cost for flying close to surfaces
RECIPES["field"] = replace(
    RECIPES["robust"], name="field", epochs=FIELD_EPOCHS, frame_stack=2, validate_every=30,
    validate_from=FIELD_EPOCHS // 2,
    sensing={"latency_ms": [0.0, 200.0], "jitter_ms": 10.0, "drop": [0.0, 0.1],
             "flow_noise": [0.0, 1.0]},
    task={"crash_reward": -3.0, "clearance_cost": 0.1, "clearance_margin": 0.5},
    validation_latency=(100.0,))
