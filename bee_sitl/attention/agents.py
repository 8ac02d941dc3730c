"""Several agents explaining one flight, each separately, in a pool of spawned processes.

The paper averages the attention of four independently trained agents; the original code
explained one agent four times. Here each agent's checkpoint gets its own job (`_agent_job`),
and each job sends back only what the analysis keeps (the smoothed map, outputs, shares), not
its SHAP values, which are large. Workers are spawned, not forked: a fork would copy torch's
thread pools and locks. Progress (one tqdm bar per agent, or a callback) travels from the
workers through a manager queue handed to each job, so no module state is shared.

Agents trained on stacked frames (``env.frame_stack`` > 1 in their metadata) see the last few
camera frames, newest first. Each job builds its agent's own input from the flight's
consecutive frames with `stacked_inputs`, the onboard process's ``FrameStack`` itself (zeros
before the first frame), so agents of different stacks explain the same flight side by side.
Their attention map stays one (H, W) map per frame (``engine.attention_map``: |SHAP| over
every channel of every stacked frame), and ``frame_share`` says how much of it each stacked
frame holds.
"""

from __future__ import annotations

import contextlib
import os
import queue as queue_mod
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bee_sitl.attention.engine import (
    ADDITIVITY_ATOL,
    additivity_error,
    attention_map,
    attribution_shares,
    background_indices,
    expected_value,
    explain,
    mean_action,
    mean_action_net,
)
from bee_sitl.task import OBS_CHANNELS, FrameStack

AgentProgress = Callable[[int, int, int], None]  # (agent, frames done, frames in all)

WORKER_DIED = ("a SHAP worker process died; if analyse_agents runs from a script, guard the "
               "script with `if __name__ == '__main__':` (workers are spawned and re-import "
               "it), or pass jobs=1")


def stacked_inputs(frames: np.ndarray, stack: int) -> np.ndarray:
    """(N, 3·stack, H, W): the input a policy of ``stack`` frames had at each of a flight's
    consecutive camera frames (N, 3, H, W), newest first, zeros before the first frame.

    Built by pushing the frames one by one through ``task.FrameStack``, as the onboard process
    does (``stack.push(f.obs)`` per answered frame), so the analysis explains what flew and
    the stacking rule lives in one place. stack 1 gives the frames themselves (a copy).
    """
    frames = np.asarray(frames, dtype=np.float32)
    _check_frames(frames)
    fs = FrameStack(stack, *frames.shape[2:])
    out = np.empty((len(frames), *fs.shape), np.float32)
    for k, f in enumerate(frames):
        out[k] = fs.push(f)
    return out


def _check_frames(frames: np.ndarray) -> None:
    """Plain camera frames only: stacked ones would be stacked again, silently wrong."""
    if frames.ndim != 4 or frames.shape[1] != OBS_CHANNELS:
        raise ValueError(f"frames {frames.shape}: need a flight's camera frames (N, "
                         f"{OBS_CHANNELS}, H, W); each agent stacks them as it was trained")


def frame_stack(policy: str | Path) -> int:
    """How many frames the policy sees (its metadata's env.frame_stack; a flow law: 1)."""
    from bee_sitl.learning.checkpoint import read_meta

    return int(read_meta(policy)["env"].get("frame_stack", 1))


def analyse_agents(policies: Sequence[str | Path], frames: np.ndarray, *,
                   background: int | float | Sequence[int] | np.ndarray = 0.1,
                   sigma: float = 1.0, seed: int = 0, jobs: int | None = 2,
                   engine: str = "batched",
                   progress: bool | AgentProgress = True) -> dict[str, Any]:
    """Explain the frames with each agent separately; maps per agent and their mean.

    frames: a flight's consecutive camera frames (N, 3, H, W), in the order the policy
    answered them; each agent sees them stacked by its own frame_stack (`stacked_inputs`).
    background: a count, a fraction of the frames (the paper: 0.1) or frame indices, drawn
    with `seed`, the same frames for every agent (as each agent saw them). jobs agents run at
    once in spawned processes (None: one per core; 1: in this process). progress: True for a
    tqdm bar per agent, or a callable (agent, done, total). Returns maps (A, N, H, W), mean
    (N, H, W), background (indices), expected_values (A, 2), outputs (A, N, 2),
    additivity_error (A,), frame_stack (A,), each agent's share of |SHAP| per observation
    channel (A, 3: |flow|, u, v, summed over its stacked frames) and per output (A, 2), and
    frame_share: per agent, its stacked frames' shares, newest first (a list: stacks differ).
    Fails if any agent's values are not additive within ADDITIVITY_ATOL.
    """
    paths = [str(p) for p in policies]
    if not paths:
        raise ValueError("no policies to analyse")
    frames = np.ascontiguousarray(frames, dtype=np.float32)
    _check_frames(frames)
    stacks = [frame_stack(p) for p in paths]
    bg_idx = background_indices(len(frames), background, seed)
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(paths)))
    bars, report = _progress(progress, len(paths), len(frames))
    try:
        if jobs == 1:
            results = [_agent_job(a, p, s, frames, bg_idx, sigma, engine, report)
                       for a, (p, s) in enumerate(zip(paths, stacks, strict=True))]
        else:
            results = _run_parallel(paths, stacks, frames, bg_idx, sigma, engine, jobs, report)
    finally:
        for b in bars:
            b.close()
    errs = np.array([r["additivity_error"] for r in results])
    if errs.max() > ADDITIVITY_ATOL:
        bad = int(errs.argmax())
        raise RuntimeError(f"{paths[bad]}: SHAP values miss the network output by "
                           f"{errs[bad]:.2e} (> {ADDITIVITY_ATOL:g})")
    maps = np.stack([r["map"] for r in results])
    return {"policies": paths, "maps": maps, "mean": maps.mean(axis=0), "background": bg_idx,
            "sigma": float(sigma), "seed": int(seed), "engine": engine,
            "expected_values": np.stack([r["expected_value"] for r in results]),
            "outputs": np.stack([r["outputs"] for r in results]),
            "additivity_error": errs, "frame_stack": np.array(stacks),
            "channel_share": np.stack([r["channel_share"] for r in results]),
            "output_share": np.stack([r["output_share"] for r in results]),
            "frame_share": [r["frame_share"] for r in results]}


def _agent_job(a: int, policy: str, stack: int, frames: np.ndarray, bg_idx: np.ndarray,
               sigma: float, engine: str, report: AgentProgress | None) -> dict[str, Any]:
    """One agent's explanation of the frames stacked as it sees them, reduced to what the
    analysis keeps (SHAP values are large); a flow law's is its analytic weights
    (``attention.laws``). Stacked here, in the worker: the parent sends each job the plain
    frames, stack times less to pickle."""
    from bee_sitl.laws import is_law_spec

    x = stacked_inputs(frames, stack)
    if is_law_spec(policy):
        from bee_sitl.attention.laws import law_job

        out = law_job(policy, x, sigma)
        if report is not None:
            report(a, len(frames), len(frames))
        return out
    cb = (lambda d, t: report(a, d, t)) if report is not None else None
    net = mean_action_net(policy)
    bg = x[bg_idx]
    sv = explain(net, x, bg, engine=engine, progress=cb, check_additivity=False)
    outputs, ev = mean_action(net, x), expected_value(net, bg)
    return {"map": attention_map(sv, sigma), "expected_value": ev, "outputs": outputs,
            "additivity_error": additivity_error(sv, outputs, ev), **attribution_shares(sv)}


def _progress(progress: bool | AgentProgress, n_agents: int,
              n_frames: int) -> tuple[list[Any], AgentProgress | None]:
    """The bars to close afterwards, and what to call with (agent, done, total), if anything."""
    if callable(progress):
        return [], progress
    if not progress:
        return [], None
    from bee_sitl.progress import bar

    bars = [bar(n_frames, f"SHAP agent {a}", "frame", position=a, leave=True)
            for a in range(n_agents)]

    def report(a: int, done: int, total: int) -> None:
        bars[a].update(done - bars[a].n)  # update, not refresh: a log gets few lines

    return bars, report


@dataclass(frozen=True)
class _QueueReport:
    """A worker's progress callback: puts (agent, done, total) on a manager queue (picklable)."""

    queue: Any

    def __call__(self, a: int, done: int, total: int) -> None:
        self.queue.put((a, done, total))


def _run_parallel(paths: list[str], stacks: list[int], frames: np.ndarray, bg_idx: np.ndarray,
                  sigma: float, engine: str, jobs: int,
                  report: AgentProgress | None) -> list[dict[str, Any]]:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # fork would copy torch's thread pools and locks
    with contextlib.ExitStack() as stack:
        q = None
        if report is not None:  # a manager's queue: its proxy pickles into each job's arguments
            try:
                q = stack.enter_context(ctx.Manager()).Queue()
            except EOFError as exc:  # the manager's process died starting up, as a worker would
                raise RuntimeError(WORKER_DIED) from exc
        pool = stack.enter_context(ProcessPoolExecutor(jobs, mp_context=ctx))
        futures = [pool.submit(_agent_job, a, p, s, frames, bg_idx, sigma, engine,
                               None if q is None else _QueueReport(q))
                   for a, (p, s) in enumerate(zip(paths, stacks, strict=True))]
        if q is None or report is None:
            wait(futures)
        else:
            while not all(f.done() for f in futures):
                with contextlib.suppress(queue_mod.Empty):
                    report(*q.get(timeout=0.2))
        try:
            results = [f.result() for f in futures]
        except BrokenProcessPool as exc:
            raise RuntimeError(WORKER_DIED) from exc
        while q is not None and report is not None:  # the last reports may follow the results
            try:
                report(*q.get_nowait())
            except queue_mod.Empty:
                break
    return results
