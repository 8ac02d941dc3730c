"""The paper's finding as numbers: does attention sit on flow discontinuities, on large flow?

Kept apart from the SHAP engine because it needs none of it: it measures any attention maps
(N, H, W) against the frames they explain — where the flow edges are (`flow_edges`), how much
attention lies on and near them, how it correlates with the flow magnitude and follows the
side with more flow. The numbers measured on the shipped agents are in docs/attention.md,
produced by benchmarks/analyse.py.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import ndimage

EDGE_RATIO = 1.5  # neighbouring magnitudes differing by more than this factor form a flow edge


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

