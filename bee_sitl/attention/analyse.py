"""`bee-sitl analyse`: a recorded flight, explained by each agent, as the paper's figures.

Reads the MCAP recording, keeps the frames the onboard policy acted on (those a command
answered; all airborne frames if no commands were recorded), checks every checkpoint against
the recording's camera, explains the frames with SHAP for **each** agent separately
(`agents`), measures the finding (`finding`), and writes the paper's figures (`figures`), an
animation and the finding as JSON.

The answered frames are the ones the onboard process pushed onto its frame stack, in order, so
an agent of ``frame_stack`` > 1 is explained on the very inputs it flew on
(``agents.stacked_inputs``); the JSON says each agent's stack and how its attribution splits
over its frames (``frame_share``, newest first). The figures and the finding measure the
attention maps against the newest frame, the one each command answered.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bee_sitl.attention.engine import ENGINES
from bee_sitl.config import option
from bee_sitl.jsonfile import write_json
from bee_sitl.learning.checkpoint import AGENT_SETS, read_meta
from bee_sitl.recording.reader import Recording, read
from bee_sitl.task import OBS_CHANNELS


def flown_frames(rec: Recording) -> list[int]:
    """Indices of the frames the policy answered (the trajectory the paper explains), which are
    also the frames fly stacked, one push each: a stacked agent's input is built from them."""
    answered = {c["seq"] for c in rec.commands}
    if answered:
        return [i for i, f in enumerate(rec.frames) if f.seq in answered]
    return [i for i, f in enumerate(rec.frames) if f.position[2] < -0.5]


def check_finite(rec: Recording, where: str) -> None:
    """A NaN or inf in a frame is damage the writer let through (its CRC covers what it was
    given): SHAP and the finding would turn it into plausible-looking numbers, so refuse."""
    for i, f in enumerate(rec.frames):
        for part in (f.obs, f.position, f.velocity, f.euler, np.array([f.t])):
            bad = part[~np.isfinite(part)]
            if bad.size:
                what = "NaN" if np.isnan(bad).any() else "inf"
                raise ValueError(f"{where}: frame {i} (seq {f.seq}) holds {what}; "
                                 "the recording is corrupt")


def check_policies(policies: list[str], obs_shape: tuple[int, int, int], where: str) -> None:
    """Every checkpoint must have been trained on camera frames of this size (3 channels each;
    a stacked agent's input is stacked from them, so its frame_stack may be anything)."""
    c, h, w = obs_shape
    for p in policies:
        meta = read_meta(p)
        cam, stack = meta["env"]["camera"], int(meta["env"].get("frame_stack", 1))
        if (cam["width"], cam["height"], OBS_CHANNELS) != (w, h, c):
            stacked = f", {stack} stacked" if stack > 1 else ""
            raise ValueError(
                f"{p}: trained on {cam['width']}x{cam['height']} frames with {OBS_CHANNELS} "
                f"channels{stacked}, but {where} has {w}x{h} with {c}; analyse it with agents "
                "trained on this camera (or record with theirs)")


def unrecorded_answers(rec: Recording) -> int:
    """Commands whose frame the recording lacks (a damaged chunk): fly stacked those frames,
    so a stacked agent's input after such a gap holds an older frame than the one it flew."""
    have = {f.seq for f in rec.frames}
    return len({c["seq"] for c in rec.commands} - have)


def pick_frame(rec: Recording, idx: list[int], tunnel: Any) -> int:
    """The paper's example frame: a column ahead, in view, closest to 3 m away."""
    import tunnels

    best, best_err = None, math.inf
    for i in idx:
        f = rec.frames[i]
        for c in tunnel.columns:
            dx, dy = c.x - f.position[0], c.y - f.position[1]
            azimuth = math.atan2(dy, dx) - f.euler[2]
            d = math.hypot(dx, dy)
            if dx > 0 and abs(azimuth) < math.radians(45) and abs(d - 3.0) < best_err:
                best, best_err = i, abs(d - 3.0)
    if best is None:  # no column comes into view: the closest approach to anything
        best = min(idx, key=lambda i: tunnels.nearest(tunnel, rec.frames[i].position, False)[0])
    return best


@dataclass
class AnalyseConfig:
    """``bee-sitl analyse``: every default here is the command's default."""

    recording: str = field(default="", metadata=option(
        "an .mcap file from `bee-sitl record` / sitl.py --record", flag="recording"))
    policy: tuple[str, ...] = field(default=(), metadata=option(
        "a checkpoint, once per agent (default: the shipped four of --agents), or a flow law "
        "(bee-law[:NAME]: its analytic weights instead of SHAP)",
        repeat=True))
    agents: str = field(default="paper", metadata=option(
        "which shipped set explains without --policy: the paper recipe's, the robust "
        "recipe's, the image recipe's (image flow) or the field recipe's (two stacked frames, "
        "latency, noisy flow)", choices=tuple(AGENT_SETS)))
    out: str = field(default="figures", metadata=option("output folder"))
    background: int | None = field(default=None, metadata=option(
        "background frames (default: 10 %% of the flown frames)", parse=int, minimum=1))
    sigma: float = field(default=1.0, metadata=option("Gaussian smoothing, px", minimum=0))
    edge_px: int = field(default=1, metadata=option(
        "pixels within this of a flow edge count as the discontinuity", minimum=0))
    tunnel: str | None = field(default=None, metadata=option(
        "tunnel of the recording (default: from its state)"))
    seed: int = field(default=0, metadata=option("draws the background frames"))
    jobs: int | None = field(default=None, metadata=option(
        "agents explained at once (default: one per core)", parse=int, minimum=1))
    animate: bool = field(default=True, metadata=option("skip the GIF",
                                                        flag="--no-animation"))
    engine: str = field(default="batched", metadata=option(
        "batched: DeepExplainer's rules in batches, checked against shap; "
        "shap: shap.DeepExplainer itself", choices=ENGINES))


def run(cfg: AnalyseConfig) -> dict[str, Any]:
    """Analyse one recording with cfg.policy (default: the shipped agents); what it wrote and
    found (attention.json)."""
    import tunnels
    from bee_sitl.attention import figures
    from bee_sitl.attention.agents import analyse_agents
    from bee_sitl.attention.finding import finding
    from bee_sitl.learning.checkpoint import shipped_agents
    from bee_sitl.viz import plots

    policies = list(cfg.policy) or [str(p) for p in shipped_agents(cfg.agents)]
    recording, out, tunnel, background = cfg.recording, cfg.out, cfg.tunnel, cfg.background
    sigma, seed, jobs, edge_px, engine = cfg.sigma, cfg.seed, cfg.jobs, cfg.edge_px, cfg.engine
    if not policies:
        raise ValueError(f"no --policy given and no shipped {cfg.agents} agents in this "
                         "install; pass the agents, e.g. --policy a.zip --policy b.zip ...")
    rec = read(recording)
    check_finite(rec, recording)
    if rec.cut:
        print(f"analyse: {recording}: {rec.cut}; analysing the complete frames", file=sys.stderr)
    idx = flown_frames(rec)
    if not idx:
        raise ValueError(f"{recording}: no flown frames in this recording")
    obs = np.stack([rec.frames[i].obs for i in idx])
    check_policies(policies, obs.shape[1:], recording)
    missing = unrecorded_answers(rec)
    if missing and any(int(read_meta(p)["env"].get("frame_stack", 1)) > 1 for p in policies):
        print(f"analyse: {recording}: {missing} answered frames are not in the recording; a "
              "stacked agent's input after each such gap holds an older frame than it flew "
              "on", file=sys.stderr)
    world = tunnels.load(tunnel or rec.tunnel or "basic")
    n_bg = background or max(1, round(0.1 * len(idx)))
    res = analyse_agents(policies, obs, background=n_bg, sigma=sigma, seed=seed, jobs=jobs,
                         engine=engine)
    maps, mean = res["maps"], res["mean"]
    found = finding(maps, mean, obs, k=edge_px)
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    k = pick_frame(rec, idx, world)
    j = idx.index(k)
    f = rec.frames[k]
    pose = np.array([*f.position, f.euler[2]])
    fov = float(read_meta(policies[0])["env"]["camera"]["fov_deg"])
    path_so_far = np.array([rec.frames[i].position[:2] for i in idx[:j + 1]])
    written = [plots.save(figures.paper_figure(world, pose, obs[j], mean[j], fov,
                                               trajectory=path_so_far),
                          outdir / "attention_frame.png"),
               plots.save(figures.agents_figure(maps[:, j], obs[j]),
                          outdir / "attention_agents.png")]
    if cfg.animate:
        poses = np.array([[*rec.frames[i].position, rec.frames[i].euler[2]] for i in idx])
        gif = outdir / "attention.gif"
        figures.animation(gif, world, poses, obs, mean, fov_deg=fov)
        written.append(gif)
    result = {"recording": str(recording), "tunnel": world.name, "frames": len(idx),
              "background": n_bg, "sigma_px": sigma, "edge_px": edge_px, "engine": engine,
              "additivity_error": [float(e) for e in res["additivity_error"]],
              "policies": [str(p) for p in policies],
              "frame_stack": [int(s) for s in res["frame_stack"]],
              "frame_share": [[float(v) for v in fs] for fs in res["frame_share"]],
              "example_frame_seq": int(f.seq),
              "cut": rec.cut, "finding": found}
    write_json(outdir / "attention.json", result)
    written.append(outdir / "attention.json")
    result["written"] = [str(w) for w in written]
    return result
