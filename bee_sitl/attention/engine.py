"""SHAP engine: DeepSHAP values of one agent's deterministic action, and the maps made of them.

Explanations are DeepSHAP values of the deterministic action (the Gaussian's mean, both
components) of `policy.MeanAction`, against a background of frames from the same flight, as in
the paper. Two engines compute the same numbers:

- ``"shap"``: ``shap.DeepExplainer`` itself. Per frame and per output it runs a forward and
  a backward pass over the frame tiled against the whole background plus the background,
  re-running the background half every time, which is too slow for the analysis's budget.
- ``"batched"`` (default): DeepExplainer's own rules for this network's layers — linear layers
  pass multipliers through, ReLU and Tanh use the rescale rule Δout/Δin (the local gradient
  where |Δin| < 1e-6), MaxPool2d uses shap's max-pool rule (|Δin| < 1e-7 → 0) — written out
  for batches of (frame, background) pairs: the background's forward pass is done once, both
  outputs share one pass, and the first conv's per-pair transposed convolutions are
  regrouped into one batched matmul (`_conv_input_phi`). Same float32 arithmetic. Tests
  compare it with ``shap.DeepExplainer`` (to 1e-6), so a change in shap's rules would show up.
  Timings and the agreement measured: docs/design-notes.md, "SHAP: DeepExplainer's rules,
  batched".

Either way the values are additive: per frame and output, the sum over channels and pixels plus
``expected_value`` (the mean output over the background) is the network's output; ``explain``
checks that itself (shap's own check is off: it is slower and its message is less clear).

`attention_map` aggregates as PAPER.md does: |SHAP| summed over outputs and channels → one map
per frame, Gaussian-smoothed (for stacked frames, the channels of all of them; their shares
apart: `attribution_shares`). Several agents at once: `bee_sitl.attention.agents`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

ENGINES = ("batched", "shap")
ADDITIVITY_ATOL = 1e-4  # sum(SHAP) + E[f] vs f; float32 DeepSHAP lands well inside it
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
    q instead of O·B·M transposed convolutions (the dominant cost).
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

    For an agent of stacked frames (C = 3·stack) the channels are those of every stacked
    frame, so a pixel's attention is what its position drove the action by, in the newest
    frame and the older ones together. All frames rather than the newest alone: the map then
    keeps the whole attribution (its total is what additivity accounts for), so an agent
    that leans on the older frame is not shown as attending to less; the older frame is the
    same camera a control period earlier, its pixels nearly where the newest frame's are.
    How much each frame holds is reported apart (`attribution_shares`' frame_share). For one
    frame this is PAPER.md's rule unchanged.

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


def attribution_shares(shap_values: np.ndarray, floor: float = 0.0) -> dict[str, np.ndarray]:
    """Where the total |SHAP| of (N, O, C, H, W) values lies, each a fraction of it:

    - channel_share (3,): per observation channel (|flow|, u, v), over all stacked frames
      (so agents of different stacks compare, and stack in one array);
    - output_share (O,): per action component;
    - frame_share (stack,): per stacked frame, newest first ([1.0] for one frame): whether
      the agent looks at the older frames at all.

    floor: the smallest total divided by (a law's all-zero weights give 0 shares, not NaN).
    """
    from bee_sitl.task import OBS_CHANNELS

    mass = np.abs(shap_values).sum(axis=(0, 3, 4), dtype=np.float64)  # (O, C)
    total = max(mass.sum(), floor)
    per = mass.sum(0).reshape(-1, OBS_CHANNELS)  # (stack, 3): frame by frame, newest first
    return {"channel_share": per.sum(0) / total, "output_share": mass.sum(1) / total,
            "frame_share": per.sum(1) / total}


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
