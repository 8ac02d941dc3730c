"""`bee-sitl train`: the paper's four independently seeded PPO agents, in parallel processes.

Read top to bottom like CleanRL: the hyper-parameters are in PAPER_PPO, one epoch is one
PPO rollout of ``steps_per_epoch`` steps and its update, then a deterministic evaluation on the
test spawns of every training tunnel, a CSV row, TensorBoard scalars and a checkpoint. A run
interrupted at any point resumes from the last completed epoch of each agent.
"""

from __future__ import annotations

import csv
import json
import multiprocessing as mp
import os
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from queue import Empty
from typing import Any

import tunnels
from bee_sitl.camera import CameraConfig
from bee_sitl.config import option
from bee_sitl.task import TRAINING_TUNNELS
from vehicle import DEFAULT_AIRFRAME

# The paper's PPO settings (PAPER.md); n_steps is the epoch length.
PAPER_PPO: dict[str, Any] = {
    "batch_size": 64, "n_epochs": 10, "learning_rate": 3e-4, "gamma": 0.99, "gae_lambda": 0.95,
    "clip_range": 0.2, "ent_coef": 0.0, "vf_coef": 0.5, "max_grad_norm": 0.5,
}


@dataclass
class TrainConfig:
    """``bee-sitl train``: the paper's recipe; every default here is the command's default."""

    out: str = field(default="runs/paper", metadata=option("run folder (resumed if it exists)"))
    agents: int = field(default=4, metadata=option("independently seeded agents", minimum=1))
    epochs: int = field(default=100, metadata=option("epochs per agent", minimum=1))
    steps_per_epoch: int = field(default=1024, metadata=option("PPO n_steps: one epoch",
                                                               minimum=1))
    seed: int = field(default=0, metadata=option("base seed; agent i gets 1000*seed + i"))
    tunnels: str = field(default=TRAINING_TUNNELS,
                         metadata=option("training tunnels: 1-6, basic,three, ..."))
    jobs: int | None = field(default=None, metadata=option(
        "agents trained at once (default: one per core)", parse=int, minimum=1))
    eval_episodes: int = field(default=4, metadata=option(
        "test episodes per tunnel after each epoch", minimum=1))
    save_every_epoch: bool = field(default=False, metadata=option("keep epochNNN.zip too"))
    camera: CameraConfig = field(default_factory=CameraConfig)  # CLI: --size, --log-magnitude
    frame_stack: int = field(default=1, metadata=option("frames stacked", minimum=1))
    airframe: str = field(default=DEFAULT_AIRFRAME, metadata=option(
        "the airframe's parameter set: a name (quad450, quad450-unshaped) or a .parm path"))
    ppo: dict[str, Any] = field(default_factory=lambda: dict(PAPER_PPO))

    def agent_seed(self, agent: int) -> int:
        return self.seed * 1000 + agent

    def env_kwargs(self) -> dict[str, Any]:
        """BeeTunnelEnv options beyond the tunnels and spawn: what fixes the observation."""
        return {"camera": asdict(self.camera), "frame_stack": self.frame_stack,
                "airframe": self.airframe}

    def identity(self) -> dict[str, Any]:
        """What must match for a run folder to be resumed rather than refused."""
        d = asdict(self)
        for k in ("agents", "epochs", "jobs", "save_every_epoch", "out"):
            d.pop(k)
        return d


EVAL_FIELDS = ["epoch", "timesteps", "wall_s", "success_rate", "crash_rate", "out_of_bounds_rate",
               "timeout_rate", "mean_progress"]


def train_agent(cfg: TrainConfig, agent: int, queue: Any = None) -> Path:
    """Train one agent to cfg.epochs, resuming from its folder; returns the final checkpoint."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.monitor import Monitor

    from bee_sitl.env import BeeTunnelEnv
    from bee_sitl.learning.checkpoint import load_model, read_meta, write_meta
    from bee_sitl.learning.evaluate import policy_actor, run_episodes, summarise
    from bee_sitl.learning.policy import policy_kwargs

    torch.set_num_threads(1)
    folder = Path(cfg.out) / f"agent{agent}"
    folder.mkdir(parents=True, exist_ok=True)
    names = tunnels.parse_spec(cfg.tunnels)
    env = Monitor(BeeTunnelEnv(tunnels=names, spawn="train", **cfg.env_kwargs()))
    env.reset(seed=cfg.agent_seed(agent))
    last = folder / "last.zip"
    epoch, spent = 0, 0.0  # epochs done and wall seconds spent on them, across resumes
    if last.is_file():
        done = read_meta(last)
        epoch, spent = int(done["epoch"]), float(done.get("wall_s", 0.0))
        model = load_model(last, env=env)
    else:
        model = PPO("MlpPolicy", env, n_steps=cfg.steps_per_epoch, policy_kwargs=policy_kwargs(),
                    seed=cfg.agent_seed(agent), device="cpu", verbose=0, **cfg.ppo)
    model.set_logger(configure(str(folder / "tb"), ["tensorboard"]))
    env_options = env.unwrapped.options()
    csv_path = folder / "eval.csv"
    per_tunnel = [f"success_{n}" for n in names]
    if not csv_path.is_file():
        with csv_path.open("w", newline="") as fh:
            csv.writer(fh).writerow(EVAL_FIELDS + per_tunnel)
    start = time.perf_counter()
    while epoch < cfg.epochs:
        model.learn(total_timesteps=cfg.steps_per_epoch, reset_num_timesteps=False)
        epoch += 1
        summary = summarise(run_episodes(policy_actor(model), names, cfg.eval_episodes,
                                         seed=cfg.agent_seed(agent), env_kwargs=cfg.env_kwargs()))
        a = summary["all"]
        for key in ("success_rate", "crash_rate", "mean_progress"):
            model.logger.record(f"eval/{key}", a[key])
        for n in names:
            model.logger.record(f"eval/success_{n}", summary[n]["success_rate"])
        model.logger.dump(step=model.num_timesteps)
        with csv_path.open("a", newline="") as fh:
            csv.writer(fh).writerow(
                [epoch, model.num_timesteps, round(spent + time.perf_counter() - start, 2)]
                + [round(a[k], 4) for k in EVAL_FIELDS[3:]]
                + [round(summary[n]["success_rate"], 4) for n in names])
        meta = {"epoch": epoch, "agent": agent, "seed": cfg.agent_seed(agent), "env": env_options,
                "train": cfg.identity(), "timesteps": model.num_timesteps,
                "eval": summary["all"], "command": _command(),
                "wall_s": round(spent + time.perf_counter() - start, 2)}
        model.save(str(last))
        write_meta(last, **meta)
        if cfg.save_every_epoch:
            model.save(str(folder / f"epoch{epoch:03d}.zip"))
            write_meta(folder / f"epoch{epoch:03d}.zip", **meta)
        if queue is not None:
            queue.put((agent, epoch, a["success_rate"]))
    final = folder / "final.zip"
    model.save(str(final))
    write_meta(final, **read_meta(last))
    return final


def _command() -> str:
    """The command line that trained this checkpoint, as the user typed it."""
    args = " ".join(shlex.quote(a) for a in sys.argv[1:])
    name = Path(sys.argv[0]).name
    if name == "bee-sitl":
        return f"bee-sitl {args}"
    if name == "train.py":
        return f"python scripts/train.py {args}"
    return "bee_sitl.train.train_agent(...) called from Python"


def _worker(cfg: TrainConfig, agent: int, queue: Any) -> None:
    try:
        train_agent(cfg, agent, queue)
        queue.put((agent, "done", None))
    except Exception as exc:  # reported by the parent as one line
        queue.put((agent, "error", f"{type(exc).__name__}: {exc}"))


def train(cfg: TrainConfig) -> list[Path]:
    """Train cfg.agents agents, cfg.jobs at a time, with one progress bar per agent."""
    from bee_sitl.progress import bar

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_file = out / "config.json"
    if cfg_file.is_file():
        old = json.loads(cfg_file.read_text())
        if old != cfg.identity():
            raise ValueError(f"{out}: holds a run with other options ({cfg_file}); "
                             "use another --out, or the same options to resume it")
    cfg_file.write_text(json.dumps(cfg.identity(), indent=2, sort_keys=True))
    jobs = cfg.jobs or min(cfg.agents, os.cpu_count() or 1)
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    bars = {a: bar(cfg.epochs, f"agent {a}", "epoch", position=a) for a in range(cfg.agents)}
    for a, b in bars.items():
        last = out / f"agent{a}" / "last.json"
        if last.is_file():
            b.update(min(json.loads(last.read_text())["epoch"], cfg.epochs))
    todo = list(range(cfg.agents))
    started: set[int] = set()
    procs: dict[int, Any] = {}
    errors: list[str] = []
    try:
        while todo or procs:
            while todo and len(procs) < jobs:
                a = todo.pop(0)
                procs[a] = ctx.Process(target=_worker, args=(cfg, a, queue), daemon=True)
                procs[a].start()
            try:
                agent, what, value = queue.get(timeout=5.0)
            except Empty:
                for a, p in list(procs.items()):
                    if not p.is_alive():
                        procs.pop(a).join()
                        errors.append(f"agent {a}: worker died (exit status {p.exitcode})")
                continue
            if what == "done":
                procs.pop(agent).join()
            elif what == "error":
                procs.pop(agent).join()
                errors.append(f"agent {agent}: {value}")
            else:
                b = bars[agent]
                if agent not in started:  # time the bar from the agent's own start
                    started.add(agent)
                    b.reset(total=cfg.epochs)
                    b.initial = b.n = what - 1  # resumed epochs do not count in the rate
                b.set_postfix(success=f"{value:.0%}", refresh=False)
                b.update(1)
    finally:
        for p in procs.values():
            p.terminate()
            p.join()
        for b in bars.values():
            b.close()
    if errors:
        raise RuntimeError("; ".join(errors))
    return [out / f"agent{a}" / "final.zip" for a in range(cfg.agents)]
