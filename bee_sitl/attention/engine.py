"""SHAP attention: where in the optic flow each agent "looks", and the paper's finding, measured.

Explanations are DeepSHAP values of the deterministic action (the Gaussian's mean, both
components) of `policy.MeanAction`, against a background of frames from the same flight, as in
the paper. Two engines compute the same numbers:

- ``"shap"``: ``shap.DeepExplainer`` itself. Per frame and per output it runs a forward and
  a backward pass over the frame tiled against the whole background plus the background,
  re-running the background half every time. Four agents × 600 frames × 60 background frames
  take ≈ 108 s on 2 cores, over the 60 s budget.
- ``"batched"`` (default): DeepExplainer's own rules for this network's layers — linear layers
  pass multipliers through, ReLU and Tanh use the rescale rule Δout/Δin (the local gradient
  where |Δin| < 1e-6), MaxPool2d uses shap's max-pool rule (|Δin| < 1e-7 → 0) — written out
  for batches of (frame, background) pairs: the background's forward pass is done once, both
  outputs share one pass, and the first conv's per-pair transposed convolutions are
  regrouped into one batched matmul (`_conv_input_phi`). Same float32 arithmetic, ≈ 25 s
  for the case above. Tests compare it with ``shap.DeepExplainer`` (≤ 1e-6; measured
  ≈ 1e-7 on all four shipped agents), so a change in shap's rules would show up.

Either way the values are additive: per frame and output, the sum over channels and pixels plus
``expected_value`` (the mean output over the background) is the network's output; ``explain``
checks that itself (shap's own check is off: it is slower and its message is less clear).

Aggregation follows PAPER.md: |SHAP| summed over outputs and channels → one map per frame,
Gaussian smoothing, mean over agents, each agent explained separately (the original code
explained one agent four times).
"""

from __future__ import annotations

import contextlib
import math
import os
import queue as queue_mod
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

ENGINES = ("batched", "shap")
ADDITIVITY_ATOL = 1e-4  # sum(SHAP) + E[f] vs f; float32 DeepSHAP lands near 1e-6
EDGE_RATIO = 1.5  # neighbouring magnitudes differing by more than this factor form a flow edge
PAIRS_PER_CHUNK = 120  # (frame, output, background) triples per batched step: measured fastest

Progress = Callable[[int, int], None]


# ---- the network ---------------------------------------------------------------------------
def mean_action_net(model_or_path: Any) -> Any:
    """`MeanAction` (eval mode) from a checkpoint path, an SB3 model, its policy or the net."""
    from bee_sitl.learning.checkpoint import load_policy
    from bee_sitl.learning.policy import MeanAction

    m = model_or_path
    if isinstance(m, str | Path):
        m = load_policy(m)[0]
    if isinstance(m, MeanAction):
        return m.eval()
    policy = getattr(m, "policy", m)
    if not hasattr(policy, "action_net"):
        raise TypeError(f"{type(model_or_path).__name__}: give a checkpoint path, an SB3 PPO "
                        "model, its policy or a MeanAction")
    return MeanAction(policy).eval()


class _OneThread:
    """torch on one thread while we run (many small ops: threads only fight other processes)."""

    def __enter__(self) -> None:
        import torch

        self.prev = torch.get_num_threads()
        torch.set_num_threads(1)

    def __exit__(self, *exc: object) -> None:
        import torch

        torch.set_num_threads(self.prev)


def mean_action(model_or_path: Any, frames: np.ndarray) -> np.ndarray:
    """(N, 2) network outputs (the deterministic action before the env's clipping)."""
    import torch

    net = mean_action_net(model_or_path)
    with _OneThread(), torch.no_grad():
        return net(torch.as_tensor(_f32(frames))).numpy()


def expected_value(model_or_path: Any, background: np.ndarray) -> np.ndarray:
    """(2,) mean output over the background: what SHAP values are measured from."""
    return mean_action(model_or_path, background).mean(axis=0)


def _f32(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


# ---- explanations --------------------------------------------------------------------------
def explain(model_or_path: Any, frames: np.ndarray, background: np.ndarray, *,
            engine: str = "batched", batch: int | None = None,
            progress: Progress | None = None, check_additivity: bool = True,
            atol: float = ADDITIVITY_ATOL) -> np.ndarray:
    """DeepSHAP values (N, 2, C, H, W) of both action components for frames (N, C, H, W).

    background (M, C, H, W) is the reference distribution (the paper: ≈ 10 % of the flight's
    frames). progress(done, total) is called after each batch of frames. With
    check_additivity, fails if any frame's values miss the output by more than atol.
    """
    if engine not in ENGINES:
        raise ValueError(f"engine {engine!r}: choose one of {', '.join(ENGINES)}")
    frames, background = _f32(frames), _f32(background)
    if frames.ndim != 4 or background.ndim != 4 or frames.shape[1:] != background.shape[1:]:
        raise ValueError(f"frames {frames.shape} and background {background.shape}: need "
                         "(N, C, H, W) and (M, C, H, W) of the same frame shape")
    if len(background) == 0:
        raise ValueError("empty background: give at least one background frame")
    net = mean_action_net(model_or_path)
    n = len(frames)
    try:
        mean_action(net, background[:1])
    except RuntimeError as exc:
        raise ValueError(f"frames of shape {frames.shape[1:]} do not fit this network; "
                         f"explain it on frames of the camera it was trained on ({exc})") from None
    with _OneThread():
        if engine == "shap":
            values = _explain_shap(net, frames, background, batch or 8, progress)
        else:
            step = batch or max(1, PAIRS_PER_CHUNK // (net.head.out_features * len(background)))
            values = _explain_batched(net, frames, background, step, progress)
    if check_additivity and n:
        err = additivity_error(values, mean_action(net, frames), expected_value(net, background))
        if err > atol:
            raise RuntimeError(f"SHAP values miss the network output by {err:.2e} (> {atol:g}); "
                               f"engine {engine!r} does not explain this network exactly")
    return values


def additivity_error(shap_values: np.ndarray, outputs: np.ndarray,
                     expected: np.ndarray) -> float:
    """max |sum over C,H,W of SHAP + expected value − output| over frames and outputs."""
    total = shap_values.astype(np.float64).sum(axis=(2, 3, 4)) + expected
    return float(np.abs(total - outputs).max()) if len(outputs) else 0.0


def _explain_shap(net: Any, frames: np.ndarray, background: np.ndarray, batch: int,
                  progress: Progress | None) -> np.ndarray:
    import torch

    with warnings.catch_warnings():  # shap's import warns about matplotlib deprecations
        warnings.simplefilter("ignore")
        import shap
    explainer = shap.DeepExplainer(net, torch.as_tensor(background))
    out = np.empty((len(frames), net.head.out_features, *frames.shape[1:]), np.float32)
    for i in range(0, len(frames), batch):
        with warnings.catch_warnings():  # shap warns about its own internals on every call
            warnings.simplefilter("ignore")
            sv = explainer.shap_values(torch.as_tensor(frames[i:i + batch]),
                                       check_additivity=False)
        out[i:i + batch] = np.moveaxis(np.asarray(sv), -1, 1)  # (B, C, H, W, O) -> (B, O, ...)
        if progress:
            progress(min(i + batch, len(frames)), len(frames))
    return out


def _layers(net: Any) -> list[Any]:
    """MeanAction's leaf modules in forward order, if the batched engine knows them all."""
    from torch import nn

    feats = getattr(net.features, "net", None)
    layers = [*feats, *net.body, net.head] if isinstance(feats, nn.Sequential) and \
        isinstance(net.body, nn.Sequential) else None
    known = (nn.Conv2d, nn.Linear, nn.Flatten, nn.ReLU, nn.Tanh, nn.MaxPool2d)
    if layers is None or not all(isinstance(m, known) for m in layers):
        raise ValueError("this network has layers the batched engine does not know; "
                         "use engine='shap'")
    return layers


def _forward(layers: list[Any], x: Any) -> tuple[list[Any], dict[int, Any]]:
    """Every layer's input (and the output last), and the argmax indices of each max-pool."""
    from torch import nn
    from torch.nn import functional as fn

    acts, idx = [x], {}
    for i, m in enumerate(layers):
        if isinstance(m, nn.MaxPool2d):
            x, idx[i] = fn.max_pool2d(x, m.kernel_size, m.stride, m.padding, m.dilation,
                                     m.ceil_mode, return_indices=True)
        else:
            x = m(x)
        acts.append(x)
    return acts, idx


def _explain_batched(net: Any, frames: np.ndarray, background: np.ndarray, step: int,
                     progress: Progress | None) -> np.ndarray:
    """DeepExplainer's rules (shap/explainers/_deep/deep_pytorch.py), batched over pairs.

    Multipliers g have shape (O, B, M, *layer shape) for O outputs, B frames and M background
    frames (size-1 axes broadcast). shap backpropagates a batch of [frame tiled M times;
    background] and keeps the background half's input gradient, so two streams are kept: gx
    (frame rows) and gb (background rows). They differ only where the rescale rule falls back
    to the local gradient, and a max-pool merges them again.
    """
    import torch
    from torch import nn
    from torch.nn import functional as fn

    layers = _layers(net)
    bg = torch.as_tensor(background)
    conv = layers[0] if isinstance(layers[0], nn.Conv2d) and layers[0].groups == 1 else None
    with torch.no_grad():
        acts_b, idx_b = _forward(layers, bg)
        n_out = acts_b[-1].shape[1]
        out = np.empty((len(frames), n_out, *frames.shape[1:]), np.float32)
        if conv is not None:  # background patches, (Q, M, C·kh·kw) for _conv_input_phi
            patches = fn.unfold(bg, conv.kernel_size, conv.dilation, conv.padding, conv.stride)
            patches = patches.permute(2, 0, 1).contiguous()
        for i in range(0, len(frames), step):
            x = torch.as_tensor(frames[i:i + step])
            acts_x, idx_x = _forward(layers, x)
            if conv is not None:
                g = _backward(layers, acts_x, idx_x, acts_b, idx_b, n_out, stop=1)
                phi = _conv_input_phi(conv, g, x, patches, bg.shape[1:])
            else:
                g = _backward(layers, acts_x, idx_x, acts_b, idx_b, n_out)
                phi = (g * (x[:, None] - bg[None])).mean(dim=2)  # (O, B, C, H, W)
            out[i:i + step] = phi.transpose(0, 1).numpy()
            if progress:
                progress(min(i + step, len(frames)), len(frames))
    return out


def _conv_input_phi(conv: Any, g: Any, x: Any, patches: Any, shape: tuple) -> Any:
    """mean over m of convᵀ(g_m) ⊙ (x − b_m), (O, B, C, H, W), without M transposed convs.

    g (O, B, M, Co, h, w) are the multipliers at the first conv's output. By linearity,
    mean_m convᵀ(g_m) ⊙ x = convᵀ(mean_m g_m) ⊙ x, and Σ_m convᵀ(g_m) ⊙ b_m is the fold of
    Σ_o W[o] · (Σ_m g_m[o, q] · patch_m[q]) over output positions q: one batched matmul over
    q instead of O·B·M transposed convolutions (the dominant cost, ≈ 4× less time).
    """
    import torch
    from torch.nn import functional as fn

    O, B, M, Co, h, w = (*g.shape[:3], conv.out_channels, *g.shape[-2:])
    g = g.expand(O, B, M, Co, h, w)
    C, H, W = shape
    q, ck = h * w, patches.shape[-1]
    first = torch.nn.grad.conv2d_input((O * B, C, H, W), conv.weight,
                                       g.mean(dim=2).reshape(O * B, Co, h, w), conv.stride,
                                       conv.padding, conv.dilation)
    first = first.reshape(O, B, C, H, W) * x
    gq = g.reshape(O * B, M, Co, q).permute(3, 0, 2, 1).reshape(q, O * B * Co, M)
    t = torch.bmm(gq, patches).reshape(q, O * B, Co, ck)
    s = (t * conv.weight.reshape(Co, ck)).sum(dim=2)  # (q, O·B, C·kh·kw)
    second = fn.fold(s.permute(1, 2, 0), (H, W), conv.kernel_size, conv.dilation, conv.padding,
                     conv.stride)
    return first - second.reshape(O, B, C, H, W) / M


def _backward(layers: list[Any], ax: list[Any], ix: dict[int, Any], ab: list[Any],
              ib: dict[int, Any], n_out: int, stop: int = 0) -> Any:
    """Background-row multipliers at the input of layer `stop`, (O, B, M, *its shape)."""
    import torch
    from torch import nn
    from torch.nn import functional as fn

    eye = torch.eye(n_out)[:, None, None, :]  # d output_o / d outputs, every pair
    gx = gb = eye
    pools = [i for i, m in enumerate(layers) if isinstance(m, nn.MaxPool2d)]
    for i in reversed(range(stop, len(layers))):
        m = layers[i]
        need_x = any(p < i for p in pools)  # the frame rows only matter to a later max-pool
        same = gx is gb
        x_in, b_in = ax[i][:, None], ab[i][None]  # (B, 1, ...), (1, M, ...)
        if isinstance(m, nn.Linear | nn.Conv2d | nn.Flatten):
            def lin(g: Any, m: Any = m, shape: tuple = tuple(ab[i].shape[1:])) -> Any:
                lead = g.shape[:3]
                if isinstance(m, nn.Linear):
                    return g @ m.weight
                if isinstance(m, nn.Flatten):
                    return g.reshape(*lead, *shape)
                gi = torch.nn.grad.conv2d_input((math.prod(lead), *shape), m.weight,
                                                g.reshape(-1, *g.shape[3:]), m.stride,
                                                m.padding, m.dilation, m.groups)
                return gi.reshape(*lead, *shape)
            gb = lin(gb)
            gx = gb if same else (lin(gx) if need_x else None)
        elif isinstance(m, nn.ReLU | nn.Tanh):
            y_x, y_b = ax[i + 1][:, None], ab[i + 1][None]
            d_in = x_in - b_in
            ratio = (y_x - y_b) / d_in
            fall = d_in.abs() < 1e-6
            if isinstance(m, nn.ReLU):
                dx, db = (x_in > 0).float(), (b_in > 0).float()
            else:
                dx, db = 1 - y_x * y_x, 1 - y_b * y_b
            rescaled_b = gb * ratio
            new_b = torch.where(fall, gb * db, rescaled_b)
            if not need_x:
                gx = None
            elif same and not bool((fall & (dx != db)).any()):
                gx = new_b  # the fallback never told the rows apart
            else:
                gx = torch.where(fall, gx * dx, rescaled_b if same else gx * ratio)
            gb = new_b
        else:  # MaxPool2d, shap's rule
            y_x, y_b = ax[i + 1][:, None], ab[i + 1][None]
            cross = torch.maximum(y_x, y_b)
            shape_in = tuple(ab[i].shape[1:])

            def unpool(v: Any, idx: Any, m: Any = m, shape_in: tuple = shape_in) -> Any:
                v = v.expand(*torch.broadcast_shapes(v.shape, idx.shape))
                u = fn.max_unpool2d(v.reshape(-1, *v.shape[3:]),
                                   idx.expand(v.shape).reshape(-1, *v.shape[3:]),
                                   m.kernel_size, m.stride, m.padding, shape_in[-2:])
                return u.reshape(*v.shape[:3], *shape_in)
            xmax = unpool(gx * (cross - y_b), ix[i][:, None])
            rmax = unpool(gb * (y_x - cross), ib[i][None])
            d_in = x_in - b_in
            g = torch.where(d_in.abs() < 1e-7, torch.zeros(()), (xmax + rmax) / d_in)
            gx = gb = g
    return gb


# ---- aggregation ---------------------------------------------------------------------------
def attention_map(shap_values: np.ndarray, sigma: float) -> np.ndarray:
    """(N, H, W): |SHAP| summed over outputs and channels, then Gaussian-smoothed per frame.

    sigma in pixels (0: none). Edges are reflected, which keeps each map's total exactly (for
    a symmetric kernel the mass a reflection brings in is the mass that left), so smoothing
    moves attention but never adds or removes it.
    """
    if shap_values.ndim != 5:
        raise ValueError(f"shap values {shap_values.shape}: need (N, outputs, C, H, W)")
    maps = np.abs(shap_values).sum(axis=(1, 2), dtype=np.float64)
    if sigma > 0:
        maps = ndimage.gaussian_filter(maps, sigma=(0, sigma, sigma), mode="reflect")
    return maps.astype(np.float32)


def background_indices(n_frames: int, background: int | float | Sequence[int] | np.ndarray,
                       seed: int = 0) -> np.ndarray:
    """Sorted frame indices of the background: a count, a fraction of n_frames, or given."""
    if isinstance(background, float):
        if not 0 < background <= 1:
            raise ValueError(f"background fraction {background}: must be in (0, 1]")
        background = max(1, round(background * n_frames))
    if isinstance(background, int | np.integer):
        if not 1 <= background <= n_frames:
            raise ValueError(f"background {background} frames: need 1..{n_frames}")
        rng = np.random.default_rng(seed)
        return np.sort(rng.choice(n_frames, size=int(background), replace=False))
    idx = np.asarray(background, dtype=int)
    if idx.ndim != 1 or len(idx) == 0 or idx.min() < 0 or idx.max() >= n_frames:
        raise ValueError(f"background indices must be a non-empty list in 0..{n_frames - 1}")
    return idx


# ---- several agents, in parallel -----------------------------------------------------------
_QUEUE: Any = None  # progress queue of a worker process


def _init_worker(q: Any) -> None:
    global _QUEUE
    _QUEUE = q


def _agent_job(a: int, policy: str, frames: np.ndarray, bg_idx: np.ndarray, sigma: float,
               engine: str, on_progress: Progress | None = None) -> dict[str, Any]:
    """One agent's explanation, reduced to what the analysis keeps (SHAP values are large)."""
    q = _QUEUE
    cb = on_progress or ((lambda d, t: q.put((a, d, t))) if q is not None else None)
    net = mean_action_net(policy)
    bg = frames[bg_idx]
    sv = explain(net, frames, bg, engine=engine, progress=cb, check_additivity=False)
    outputs, ev = mean_action(net, frames), expected_value(net, bg)
    mass = np.abs(sv).sum(axis=(0, 3, 4), dtype=np.float64)  # (O, C)
    return {"map": attention_map(sv, sigma), "expected_value": ev, "outputs": outputs,
            "additivity_error": additivity_error(sv, outputs, ev),
            "channel_share": mass.sum(0) / mass.sum(), "output_share": mass.sum(1) / mass.sum()}


def analyse_agents(policies: Sequence[str | Path], frames: np.ndarray, *,
                   background: int | float | Sequence[int] | np.ndarray = 0.1,
                   sigma: float = 1.0, seed: int = 0, jobs: int | None = 2,
                   engine: str = "batched",
                   progress: bool | Callable[[int, int, int], None] = True) -> dict[str, Any]:
    """Explain the frames with each agent separately; maps per agent and their mean.

    background: a count, a fraction of the frames (the paper: 0.1) or frame indices, drawn
    with `seed`, the same frames for every agent. jobs agents run at once in spawned processes
    (None: one per core; 1: in this process). progress: True for a tqdm bar per agent, or a
    callable (agent, done, total). Returns maps (A, N, H, W), mean (N, H, W), background
    (indices), expected_values (A, 2), outputs (A, N, 2), additivity_error (A,), and each
    agent's share of |SHAP| per channel (A, C) and per output (A, 2). Fails if any agent's
    values are not additive within ADDITIVITY_ATOL.
    """
    paths = [str(p) for p in policies]
    if not paths:
        raise ValueError("no policies to analyse")
    frames = _f32(frames)
    bg_idx = background_indices(len(frames), background, seed)
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(paths)))
    bars, report = _progress(progress, len(paths), len(frames))
    try:
        if jobs == 1:
            results = [_agent_job(a, p, frames, bg_idx, sigma, engine,
                                  (lambda d, t, a=a: report(a, d, t)))
                       for a, p in enumerate(paths)]
        else:
            results = _run_parallel(paths, frames, bg_idx, sigma, engine, jobs, report)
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
            "additivity_error": errs,
            "channel_share": np.stack([r["channel_share"] for r in results]),
            "output_share": np.stack([r["output_share"] for r in results])}


def _progress(progress: bool | Callable[[int, int, int], None], n_agents: int,
              n_frames: int) -> tuple[list[Any], Callable[[int, int, int], None]]:
    if callable(progress):
        return [], progress
    if not progress:
        return [], lambda a, d, t: None
    from tqdm import tqdm

    bars = [tqdm(total=n_frames, desc=f"SHAP agent {a}", unit="frame", position=a,
                 leave=True, dynamic_ncols=True) for a in range(n_agents)]

    def report(a: int, done: int, total: int) -> None:
        bars[a].n = done
        bars[a].refresh()

    return bars, report


def _run_parallel(paths: list[str], frames: np.ndarray, bg_idx: np.ndarray, sigma: float,
                  engine: str, jobs: int,
                  report: Callable[[int, int, int], None]) -> list[dict[str, Any]]:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # fork would copy torch's thread pools and locks
    q = ctx.Queue()
    with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker,
                             initargs=(q,)) as pool:
        futures = [pool.submit(_agent_job, a, p, frames, bg_idx, sigma, engine)
                   for a, p in enumerate(paths)]
        while not all(f.done() for f in futures):
            with contextlib.suppress(queue_mod.Empty):
                report(*q.get(timeout=0.2))
        try:
            results = [f.result() for f in futures]
        except BrokenProcessPool as exc:
            raise RuntimeError(
                "a SHAP worker process died; if analyse_agents runs from a script, guard the "
                "script with `if __name__ == '__main__':` (workers are spawned and re-import "
                "it), or pass jobs=1") from exc
    while True:  # the last reports may arrive after the results
        try:
            report(*q.get_nowait())
        except queue_mod.Empty:
            break
    return results


# ---- the finding ---------------------------------------------------------------------------
def flow_edges(frames: np.ndarray, ratio: float = EDGE_RATIO) -> np.ndarray:
    """(N, H, W) bool: pixels on a flow discontinuity, from the magnitude channel (0).

    Two 4-neighbours (left/right or up/down) form an edge if exactly one of them has zero flow
    (sky next to a surface) or both move and their magnitudes differ by more than `ratio`
    (default 1.5×; a depth step, e.g. a column in front of a wall). Both pixels of the pair are
    edge pixels. Assumes channel 0 is |flow|/f (not the log option).
    """
    mag = np.asarray(frames)[:, 0]
    edge = np.zeros(mag.shape, bool)
    for axis in (1, 2):
        a = np.take(mag, range(mag.shape[axis] - 1), axis=axis)
        b = np.take(mag, range(1, mag.shape[axis]), axis=axis)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        pair = ((a == 0) != (b == 0)) | ((lo > 0) & (hi > ratio * lo))
        sl_a = [slice(None)] * 3
        sl_b = [slice(None)] * 3
        sl_a[axis], sl_b[axis] = slice(0, -1), slice(1, None)
        edge[tuple(sl_a)] |= pair
        edge[tuple(sl_b)] |= pair
    return edge


def discontinuity_mask(frames: np.ndarray, k: int = 1, ratio: float = EDGE_RATIO) -> np.ndarray:
    """(N, H, W) bool: pixels within k px (Chebyshev: a (2k+1)² square) of a flow edge."""
    edge = flow_edges(frames, ratio)
    if k <= 0:
        return edge
    return ndimage.binary_dilation(edge, structure=np.ones((1, 2 * k + 1, 2 * k + 1), bool))


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    a = np.asarray(a, np.float64).ravel()
    b = np.asarray(b, np.float64).ravel()
    a, b = a - a.mean(), b - b.mean()
    den = math.sqrt(float(a @ a) * float(b @ b))
    return float(a @ b / den) if den > 0 else math.nan


def _density_ratio(att: np.ndarray, mask: np.ndarray) -> float:
    n_on, n_off = int(mask.sum()), int((~mask).sum())
    if n_on == 0 or n_off == 0:
        return math.nan
    on = float(att[mask].sum(dtype=np.float64)) / n_on
    off = float(att[~mask].sum(dtype=np.float64)) / n_off
    if off == 0:
        return math.inf if on > 0 else math.nan
    return on / off


def _halves(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame totals of the left and right image halves (the middle column of odd widths
    in neither)."""
    w = a.shape[-1]
    left = a[..., : w // 2].sum(axis=(-2, -1), dtype=np.float64)
    right = a[..., w - w // 2:].sum(axis=(-2, -1), dtype=np.float64)
    return left, right


def _measures(att: np.ndarray, mag: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    total = float(att.sum(dtype=np.float64))
    left, right = _halves(att)
    mleft, mright = _halves(mag)
    with np.errstate(invalid="ignore", divide="ignore"):
        asym = (left - right) / (left + right)
        masym = (mleft - mright) / (mleft + mright)
    ok = np.isfinite(asym) & np.isfinite(masym)
    lr = float(left.sum() + right.sum())
    return {
        "edge_ratio": _density_ratio(att, mask),
        "edge_mass_share": float(att[mask].sum(dtype=np.float64)) / total if total > 0
        else math.nan,
        "magnitude_corr": _pearson(att, mag),
        "left_share": float(left.sum()) / lr if lr > 0 else math.nan,
        "lr_asymmetry_corr": _pearson(asym[ok], masym[ok]) if ok.sum() > 1 else math.nan,
    }


def finding(maps: np.ndarray, mean: np.ndarray, frames: np.ndarray, k: int = 1,
            ratio: float = EDGE_RATIO) -> dict[str, Any]:
    """The paper's finding as numbers, per agent ("agent0", …) and for the mean map ("mean").

    For each attention map set (N, H, W), over all pixels of all frames:
    - edge_ratio: mean attention per pixel on flow discontinuities (within k px of a flow edge,
      see `flow_edges`) over the mean attention per pixel elsewhere. 1 = no preference;
      inf if all attention is on discontinuities.
    - edge_mass_share: the fraction of all attention that lies on discontinuities (compare
      with discontinuity_pixel_share, the fraction of pixels that do).
    - magnitude_corr: Pearson correlation of attention with the flow magnitude (channel 0).
    - left_share: attention in the left image half over both halves (0.5 = balanced).
    - lr_asymmetry_corr: across frames, Pearson correlation of attention's (L − R)/(L + R)
      with the flow magnitude's: > 0 when attention follows the side with more flow (the
      nearer wall), as a centring agent's would.
    Plain floats (nan where undefined), so json.dumps writes it (as NaN / Infinity).
    """
    maps, mean, frames = np.asarray(maps), np.asarray(mean), np.asarray(frames)
    if maps.ndim != 4 or mean.shape != maps.shape[1:] or frames.shape[0] != mean.shape[0] or \
            frames.shape[2:] != mean.shape[1:]:
        raise ValueError(f"maps {maps.shape}, mean {mean.shape}, frames {frames.shape}: need "
                         "(A, N, H, W), (N, H, W) and (N, C, H, W)")
    mask = discontinuity_mask(frames, k, ratio)
    mag = frames[:, 0]
    out: dict[str, Any] = {
        "k_px": int(k), "edge_rule": f"4-neighbours with |flow| ratio > {ratio:g} or one zero",
        "frames": len(frames),
        "discontinuity_pixel_share": float(mask.mean()) if mask.size else math.nan,
        "flow_left_share": _measures(mag, mag, mask)["left_share"],
    }
    for a, m in enumerate(maps):
        out[f"agent{a}"] = _measures(m, mag, mask)
    out["mean"] = _measures(mean, mag, mask)
    return out
