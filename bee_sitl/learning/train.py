"""`bee-sitl train`: four independently seeded PPO agents, in parallel processes.

Read top to bottom like CleanRL: the recipe (``bee_sitl.learning.recipes``: ``paper`` or
``robust``) fixes the PPO settings, the number of envs stepped together and what the episodes
fly; one epoch is one PPO rollout of ``steps_per_epoch`` steps and its update. Every
``validate_every`` epochs the deterministic policy is validated on episodes the test never
uses (the *training* spawn regions with their own seeds, and with ``robust`` generated
validation tunnels and crosswinds); the best validation so far (the worst of: its worst
training tunnel's success, its generated tunnels' success, its worst tunnel in each crosswind;
then the success over all its episodes, then mean progress) is kept as ``best.zip`` beside
``last.zip``.
Each validation is a row of ``eval.csv`` (with the epoch's rollout, update and validation
times) and TensorBoard scalars. A run interrupted at any point resumes from the last
completed epoch of each agent. The agents run in local processes (``bee_sitl.learning.jobs``)
or, with ``--ray``, as Ray tasks (``bee_sitl.learning.cluster``): the same ``train_agent``,
the same seeds, the same checkpoints.
"""

from __future__ import annotations

import csv
import json
import os
import shlex
import socket
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import tunnels
from bee_sitl.camera import CameraConfig
from bee_sitl.config import RAY_OPTION, option
from bee_sitl.learning.jobs import Tagged, backend, run_calls
from bee_sitl.learning.recipes import PAPER_PPO, RECIPES, Recipe
from bee_sitl.task import TRAINING_TUNNELS
from tunnels import pools
from vehicle import DEFAULT_AIRFRAME, Wind

__all__ = ["PAPER_PPO", "TrainConfig", "agent_job", "prepare", "train", "train_agent"]

VALIDATION_SEED = 10_000  # + agent: seeds no test evaluation uses (those start at 0)


@dataclass
class TrainConfig:
    """``bee-sitl train``; every default here is the command's default (None: the recipe's)."""

    recipe: str = field(default="paper", metadata=option(
        "paper: the paper's setting exactly; robust: generated tunnels, wind, 8 envs, annealed "
        "learning rate; image: robust on flow from pictures; field: robust with latency, lost "
        "frames and flow noise (bee_sitl/learning/recipes.py)", choices=tuple(RECIPES)))
    out: str | None = field(default=None, metadata=option(
        "run folder, resumed if it exists (default: runs/<recipe>)"))
    agents: int = field(default=4, metadata=option("independently seeded agents", minimum=1))
    epochs: int | None = field(default=None, metadata=option(
        "epochs per agent (default: the recipe's, 100)", parse=int, minimum=1))
    steps_per_epoch: int | None = field(default=None, metadata=option(
        "env steps per PPO rollout, all envs together (default: the recipe's)", parse=int,
        minimum=1))
    seed: int = field(default=0, metadata=option("base seed; agent i gets 1000*seed + i"))
    tunnels: str = field(default=TRAINING_TUNNELS,
                         metadata=option("training tunnels: 1-6, basic,three, ..."))
    jobs: int | None = field(default=None, metadata=option(
        "agents trained at once (default: one per core)", parse=int, minimum=1))
    eval_episodes: int | None = field(default=None, metadata=option(
        "validation episodes per training tunnel at each validation (default: the recipe's, "
        "4)", parse=int, minimum=1))
    save_every_epoch: bool = field(default=False, metadata=option(
        "keep epochNNN.zip of every validated epoch too"))
    camera: CameraConfig = field(default_factory=CameraConfig)  # CLI: --size, --log-magnitude
    frame_stack: int | None = field(default=None, metadata=option(
        "camera frames stacked in the observation (default: the recipe's)", parse=int,
        minimum=1))
    airframe: str = field(default=DEFAULT_AIRFRAME, metadata=option(
        "the airframe's parameter set: a name (quad450, quad450-unshaped) or a .parm path"))
    ray: str | None = field(default=None, metadata=option(**RAY_OPTION))
    storage: str | None = field(default=None, metadata=option(
        "folder the run folder (--out) is in; with --ray on a cluster, one every node mounts "
        "at this same path (a shared filesystem: the agents write there)"))
    ppo: dict[str, Any] | None = None  # the recipe's PPO settings, overridden (Python only)

    def plan(self) -> Recipe:
        """The recipe with this config's overrides applied."""
        r = RECIPES[self.recipe]
        r = replace(r, epochs=self.epochs or r.epochs,
                    steps_per_epoch=self.steps_per_epoch or r.steps_per_epoch,
                    validation_episodes=self.eval_episodes or r.validation_episodes,
                    frame_stack=self.frame_stack or r.frame_stack,
                    ppo={**r.ppo, **(self.ppo or {})})
        if r.steps_per_epoch % r.n_envs:
            raise ValueError(f"--steps-per-epoch {r.steps_per_epoch}: must be a multiple of the "
                             f"{r.name} recipe's {r.n_envs} envs")
        return r

    @property
    def folder(self) -> Path:
        return Path(self.storage or "") / (self.out or f"runs/{self.recipe}")

    def agent_seed(self, agent: int) -> int:
        return self.seed * 1000 + agent

    def env_kwargs(self) -> dict[str, Any]:
        """BeeTunnelEnv options beyond the tunnels and spawn: what fixes the observation."""
        r = self.plan()
        camera = self.camera.with_source(r.flow_source) if r.flow_source else self.camera
        kw = {"camera": asdict(camera), "frame_stack": r.frame_stack, "airframe": self.airframe}
        if r.task:
            kw["task"] = dict(r.task)
        return kw

    def pools(self, jobs: int = 1) -> tuple[list[Path], list[Path]]:
        """The run's generated training and validation tunnels (drawn once, in the folder)."""
        r = self.plan()
        out = self.folder / "tunnels"
        train = pools.write_set(out / "train", pools.TRAINING_SEED, r.pool, "train", jobs,
                                **r.pool_options) if r.pool else []
        val = pools.write_set(out / "validation", pools.VALIDATION_SEED, r.validation_pool,
                              "val", jobs, **r.validation_options) if r.validation_pool else []
        return train, val

    def identity(self) -> dict[str, Any]:
        """What must match for a run folder to be resumed rather than refused."""
        d = asdict(self)
        for k in ("agents", "epochs", "jobs", "save_every_epoch", "out", "ray", "storage"):
            d.pop(k)
        r = asdict(self.plan())
        r.pop("epochs")
        d["plan"] = json.loads(json.dumps(r))  # the recipe as resolved, as it reads back
        for k in ("ppo", "steps_per_epoch", "eval_episodes", "frame_stack"):
            d.pop(k)
        return d


EVAL_FIELDS = ["epoch", "timesteps", "wall_s", "rollout_s", "update_s", "validate_s",
               "success_rate", "crash_rate", "out_of_bounds_rate", "timeout_rate",
               "mean_progress"]


def _timer_callback() -> Any:
    """An SB3 callback noting when the rollout ends, so an epoch's time splits in two."""
    from stable_baselines3.common.callbacks import BaseCallback

    class RolloutEnd(BaseCallback):
        rollout_end = 0.0

        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            self.rollout_end = time.perf_counter()

    return RolloutEnd()


def train_agent(cfg: TrainConfig, agent: int, queue: Any = None) -> Path:
    """Train one agent to its recipe's epochs, resuming from its folder; returns best.zip."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.utils import ConstantSchedule
    from stable_baselines3.common.vec_env import DummyVecEnv

    from bee_sitl.env import BeeTunnelEnv
    from bee_sitl.learning.actors import model_actor
    from bee_sitl.learning.checkpoint import load_model, read_meta, shipped_agents, write_meta
    from bee_sitl.learning.evaluate import EpisodeRunner, summarise
    from bee_sitl.learning.memory import KeptRolloutBuffer, keep_freed_memory
    from bee_sitl.learning.policy import policy_kwargs

    torch.set_num_threads(1)
    keep_freed_memory()
    r = cfg.plan()
    folder = cfg.folder / f"agent{agent}"
    folder.mkdir(parents=True, exist_ok=True)
    names = tunnels.parse_spec(cfg.tunnels)
    train_pool, val_pool = cfg.pools()
    kw = {**cfg.env_kwargs(), "tunnels": names, "spawn": "train",
          "pool": [tunnels.load(p) for p in train_pool],  # once for all r.n_envs envs
          "pool_share": r.pool_share,
          "pool_replay": r.pool_replay, "wind": r.wind, "sensing": r.sensing}
    env = DummyVecEnv([lambda: Monitor(BeeTunnelEnv(**kw)) for _ in range(r.n_envs)])
    last, best = folder / "last.zip", folder / "best.zip"
    epoch, spent, best_score = 0, 0.0, None  # across resumes
    if last.is_file():
        done = read_meta(last)
        epoch, spent = int(done["epoch"]), float(done.get("wall_s", 0.0))
        best_score = read_meta(best)["validation"]["score"] if best.is_file() else None
        model = load_model(last, env=env)
    elif r.start_from:  # go on from a shipped agent, with this recipe's settings
        start = shipped_agents(r.start_from)
        model = load_model(start[agent % len(start)], env=env, n_steps=r.steps_per_epoch //
                           r.n_envs, seed=cfg.agent_seed(agent), verbose=0, **r.ppo)
    else:
        model = PPO("MlpPolicy", env, n_steps=r.steps_per_epoch // r.n_envs,
                    policy_kwargs=policy_kwargs(), seed=cfg.agent_seed(agent), device="cpu",
                    verbose=0, **r.ppo)
    model.rollout_buffer = KeptRolloutBuffer(  # not a saved setting: checkpoints stay SB3's
        model.n_steps, env.observation_space, env.action_space, "cpu",
        gae_lambda=model.gae_lambda, gamma=model.gamma, n_envs=r.n_envs)
    model.set_logger(configure(str(folder / "tb"), ["tensorboard"]))
    env_options = env.envs[0].unwrapped.options()
    runner = EpisodeRunner(cfg.env_kwargs())  # still air: the condition the test reports
    csv_path = folder / "eval.csv"
    per_tunnel = [f"success_{n}" for n in names] + (["success_generated"] if val_pool else []) \
        + [f"success_wind{w:+g}" for w in r.validation_wind] \
        + [f"success_latency{ms:g}" for ms in r.validation_latency]
    if not csv_path.is_file():
        with csv_path.open("w", newline="") as fh:
            csv.writer(fh).writerow(EVAL_FIELDS + per_tunnel)
    start = time.perf_counter()
    timer = _timer_callback()
    identity, command = cfg.identity(), _command()  # the same for every epoch's metadata
    while epoch < r.epochs:
        if r.anneal_lr:
            model.learning_rate = r.ppo["learning_rate"] * (1.0 - epoch / r.epochs)
            model.lr_schedule = ConstantSchedule(model.learning_rate)
        t0 = time.perf_counter()
        model.learn(total_timesteps=r.steps_per_epoch, reset_num_timesteps=False,
                    callback=timer)
        t1 = time.perf_counter()
        epoch += 1
        meta = {"epoch": epoch, "agent": agent, "seed": cfg.agent_seed(agent), "env": env_options,
                "train": identity, "recipe": r.name, "timesteps": model.num_timesteps,
                "command": command, "wall_s": round(spent + t1 - start, 2)}
        validated = None  # the validation success rate, on the epochs that have one
        if r.validates(epoch):
            act = model_actor(model)
            seed = VALIDATION_SEED + agent
            eps = runner.run(act, names, r.validation_episodes, seed=seed, spawn="train")
            gen = runner.run(act, [str(p) for p in val_pool], 1, seed=seed, spawn="train")
            harder = [runner.run(act, names, r.validation_episodes, seed=seed + 1000 * (i + 1),
                                spawn="train", wind=Wind(east=w))
                     for i, w in enumerate(r.validation_wind)]
            harder += [runner.run(act, names, r.validation_episodes, seed=seed + 1000 * (i + 11),
                                 spawn="train", sensing={"latency_ms": ms})
                      for i, ms in enumerate(r.validation_latency)]
            summary = summarise(eps + gen + [e for h_eps in harder for e in h_eps])
            a = summary["all"]
            # The worst of: the worst training tunnel in still air, the generated tunnels, the
            # worst training tunnel in each crosswind and at each latency. An epoch that fails
            # one is not the best.
            still = summarise(eps)  # summary's per-tunnel rows would mix in the harder ones
            cells = [still[n]["success_rate"] for n in names]
            worst = [min(cells)]
            if gen:
                cells.append(summarise(gen)["all"]["success_rate"])
                worst.append(cells[-1])
            for h_eps in harder:
                by = summarise(h_eps)
                cells.append(by["all"]["success_rate"])
                worst.append(min(by[n]["success_rate"] for n in names))
            score = [min(worst), a["success_rate"], a["mean_progress"]]
            validate_s = time.perf_counter() - t1
            for key in ("success_rate", "crash_rate", "mean_progress"):
                model.logger.record(f"validation/{key}", a[key])
            for name, v in zip(per_tunnel, cells, strict=True):
                model.logger.record(f"validation/{name}", v)
            model.logger.dump(step=model.num_timesteps)
            with csv_path.open("a", newline="") as fh:
                csv.writer(fh).writerow(
                    [epoch, model.num_timesteps, round(spent + time.perf_counter() - start, 2),
                     round(timer.rollout_end - t0, 3), round(t1 - timer.rollout_end, 3),
                     round(validate_s, 3)]
                    + [round(a[k], 4) for k in EVAL_FIELDS[6:]] + [round(v, 4) for v in cells])
            meta["validation"] = {"score": score, "summary": a, "seed": seed,
                                  "episodes": len(eps) + len(gen) + sum(map(len, harder))}
            if best_score is None or score >= best_score:
                best_score = score
                model.save(str(best))
                write_meta(best, **meta)
            if cfg.save_every_epoch:
                model.save(str(folder / f"epoch{epoch:03d}.zip"))
                write_meta(folder / f"epoch{epoch:03d}.zip", **meta)
            validated = a["success_rate"]
        if queue is not None:
            queue.put((agent, epoch, validated))
        model.save(str(last))
        write_meta(last, **meta)
    return best


def _command() -> str:
    """The command line that trained this checkpoint, as the user typed it."""
    args = " ".join(shlex.quote(a) for a in sys.argv[1:])
    name = Path(sys.argv[0]).name
    if name == "bee-sitl":
        return f"bee-sitl {args}"
    if name == "train.py":
        return f"python scripts/train.py {args}"
    return "bee_sitl.train.train_agent(...) called from Python"


def agent_job(cfg: TrainConfig, agent: int, job: int, queue: Any) -> str:
    """One agent as a job of ``jobs.run_calls`` (a local process or a Ray task): its progress
    tagged with ``job``, its best.zip returned. The run folder must be the one ``prepare``
    wrote: on a cluster node that does not share it, one line says so before any training."""
    if not (cfg.folder / "config.json").is_file():
        raise FileNotFoundError(
            f"{cfg.folder}: not found on {socket.gethostname()}; with --ray on a cluster the "
            "run folder must be on a filesystem every node mounts at the same path (--storage)")
    return str(train_agent(cfg, agent, Tagged(queue, job)))


def prepare(cfg: TrainConfig, jobs: int = 1) -> TrainConfig:
    """The run folder made (or checked to hold this run, to resume it) with its config.json
    and generated tunnels, drawn once here rather than by every agent at once; returns the
    config with the folder absolute, as workers elsewhere (Ray's) must find it."""
    out = cfg.folder.resolve()
    out.mkdir(parents=True, exist_ok=True)
    cfg_file = out / "config.json"
    if cfg_file.is_file():
        old = json.loads(cfg_file.read_text())
        if old != cfg.identity():
            raise ValueError(f"{cfg.folder}: holds a run with other options "
                             f"({cfg.folder / 'config.json'}); "
                             "use another --out, or the same options to resume it")
    cfg_file.write_text(json.dumps(cfg.identity(), indent=2, sort_keys=True))
    cfg = replace(cfg, out=str(out), storage=None)
    cfg.pools(jobs)
    return cfg


def done_epochs(folder: Path) -> int:
    """Epochs an agent's folder holds (its last.zip's), 0 for none yet."""
    last = folder / "last.json"
    return int(json.loads(last.read_text())["epoch"]) if last.is_file() else 0


def train(cfg: TrainConfig) -> list[Path]:
    """Train cfg.agents agents, cfg.jobs at a time (with --ray: as the cluster's cores allow),
    with one progress bar per agent."""
    with backend(cfg.ray, cfg.jobs):
        return _train(cfg)


def _train(cfg: TrainConfig) -> list[Path]:
    from bee_sitl.progress import bar

    jobs = cfg.jobs or min(cfg.agents, os.cpu_count() or 1)
    shown = cfg.folder  # as the user gave it
    cfg = prepare(cfg, jobs)
    out = cfg.folder
    epochs = cfg.plan().epochs
    bars = {a: bar(epochs, f"agent {a}", "epoch", position=a) for a in range(cfg.agents)}
    for a, b in bars.items():
        b.update(min(done_epochs(out / f"agent{a}"), epochs))
    started: set[int] = set()

    def progress(msg: tuple[int, int, float | None]) -> None:
        agent, epoch, value = msg
        b = bars[agent]
        if agent not in started:  # time the bar from the agent's own start
            started.add(agent)
            b.reset(total=epochs)
            b.initial = b.n = epoch - 1  # resumed epochs do not count in the rate
        if value is not None:
            b.set_postfix(validation=f"{value:.0%}", refresh=False)
        b.update(1)

    try:
        errors = run_calls(agent_job, [(cfg, a, a) for a in range(cfg.agents)], jobs,
                           cfg.ray, on_message=progress)
    finally:
        for b in bars.values():
            b.close()
    if errors:
        raise RuntimeError("; ".join(f"agent {a}: {e}" for a, e in sorted(errors.items())))
    return [shown / f"agent{a}" / "best.zip" for a in range(cfg.agents)]
