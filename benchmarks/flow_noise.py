"""Fit bee_sitl.camera.noise.FlowNoise to the image-flow estimator's measured error, and check it.

Run: python benchmarks/flow_noise.py [--quick] [--write] [--figure runs/flow_noise.png]
                                     [--episodes 2] [--stride 2] [--seed 0]
1. Flights and truth exactly as benchmarks/flow_estimation.py makes them (robust agent 0,
   tunnels 1-6); every ``--stride``-th pair of pictures estimated by the default camera's
   estimator (80x60 DIS, derotated), held against the geometric flow.
2. Fit, per image cell (3 rows x 4 columns of the image) and per bin of the true magnitude
   |g| / f (rad/s): the share zeroed; over the rest, gain = median of the along-flow
   component over |g| (under 0.1 rad/s: median over median); σ_along, σ_across = 1.4826 ·
   MAD (rad/s) of the along-flow residual and of the across-flow component; the standardised
   residuals' |z| quantiles (one heavy-tailed shape for all); a sky pixel with a non-sky
   4-neighbour: the share given a flow and the median of its |flow| over the mean of its
   non-sky neighbours' true flow. Cells with too few pixels take their bin's pooled values.
3. Check: flow_estimation.Stats of (a) the estimator and (b) geometric + FlowNoise(scale 1),
   both against geometric, side by side: relative EPE median / p90 per region and per
   magnitude bin, angle, the zeroed and sky shares; apply()'s time at 80x60 on one core.
``--write`` writes bee_sitl/camera/flow_noise.toml (then checks the written model).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import flow_estimation as fe
import numpy as np

ROWS, COLS = 3, 4
EDGES = (0.0, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2)  # rad/s: lower edges of |g| / f bins
MIN_PIXELS = 400  # a cell with fewer takes its bin's pooled fit
PROBS = tuple(float(p) for p in np.round(np.concatenate(
    [np.linspace(0.0, 0.9, 19), np.linspace(0.92, 0.98, 4), [0.99, 0.995, 0.999]]), 4))
TOML = Path(__file__).resolve().parents[1] / "bee_sitl/camera/flow_noise.toml"


def collect(flights: list[fe.Flight], stride: int) -> list[tuple[np.ndarray, ...]]:
    """(truth, estimate, sky mask) per flight: (P, 2, N) px/s, (P, N) bool."""
    from bee_sitl.camera.estimate import FlowEstimator

    est = FlowEstimator(fe.camera_config(1))
    out = []
    for fl in flights:
        ks = np.arange(1, len(fl.pos), stride)
        pics = fe.pictures(fl, 1, ks)
        out.append((fl.truth[ks], fe.estimate(est, pics, fl, ks).astype(np.float32),
                    fl.masks["sky"][ks], ks))
    return out


def _cells(H: int, W: int) -> np.ndarray:
    r = np.minimum(np.arange(H) * ROWS // H, ROWS - 1)
    q = np.minimum(np.arange(W) * COLS // W, COLS - 1)
    return (r[:, None] * COLS + q[None, :]).ravel()


def _nbr_mean(flow: np.ndarray, solid: np.ndarray, H: int, W: int) -> tuple[np.ndarray, ...]:
    """(P, 2, N) sum of the 4-neighbours' flow and (P, N) count of non-sky ones."""
    P = flow.shape[0]
    f = flow.reshape(P, 2, H, W)
    s = solid.reshape(P, H, W).astype(np.float32)
    su, cnt = np.zeros_like(f), np.zeros_like(s)
    for d, o in (((slice(1, None), slice(None)), (slice(None, -1), slice(None))),
                 ((slice(None, -1), slice(None)), (slice(1, None), slice(None))),
                 ((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                 ((slice(None), slice(None, -1)), (slice(None), slice(1, None)))):
        su[(slice(None), slice(None), *d)] += f[(slice(None), slice(None), *o)]
        cnt[(slice(None), *d)] += s[(slice(None), *o)]
    return su.reshape(P, 2, H * W), cnt.reshape(P, H * W)


def pixels(data: list[tuple[np.ndarray, ...]], f: float, H: int, W: int) -> dict[str, Any]:
    """The per-pixel quantities the fit needs, pooled over flights."""
    cell = _cells(H, W)
    acc: dict[str, list[np.ndarray]] = {k: [] for k in
                                        ("m", "a", "c", "zero", "cell", "sky_on", "sky_r")}
    for truth, est, sky, _ in data:
        g = truth / f
        e = est / f
        m = np.hypot(g[:, 0], g[:, 1])
        solid = ~sky & (m > 0)
        gh = g / np.maximum(m, 1e-12)[:, None]
        a = (e * gh).sum(axis=1)
        c = e[:, 1] * gh[:, 0] - e[:, 0] * gh[:, 1]
        zero = (e[:, 0] == 0) & (e[:, 1] == 0)
        acc["m"].append(m[solid])
        acc["a"].append(a[solid])
        acc["c"].append(c[solid])
        acc["zero"].append(zero[solid])
        acc["cell"].append(np.broadcast_to(cell, m.shape)[solid])
        su, cnt = _nbr_mean(g, solid, H, W)
        border = sky & (cnt > 0)
        ref = np.hypot(su[:, 0], su[:, 1]) / np.maximum(cnt, 1)
        acc["sky_on"].append(~zero[border])
        on = border & ~zero & (ref > 0)
        acc["sky_r"].append(np.hypot(e[:, 0], e[:, 1])[on] / ref[on])
    return {k: np.concatenate(v) for k, v in acc.items()}


def _robust(m: np.ndarray, a: np.ndarray, c: np.ndarray) -> tuple[float, float, float]:
    """gain, σ_along, σ_across. Under 0.1 rad/s a / m is mostly noise over a tiny m (median
    ratios of -2 to 5): there the gain is median(a) / median(m), and always in [0.05, 2]."""
    slow = float(np.median(m)) < EDGES[1]
    gain = float(np.median(a) / np.median(m) if slow else np.median(a / m))
    gain = min(max(gain, 0.05), 2.0)
    r = a - gain * m
    s_al = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    s_ac = 1.4826 * float(np.median(np.abs(c - np.median(c))))
    return gain, max(s_al, 1e-4), max(s_ac, 1e-4)


def fit(px: dict[str, Any]) -> dict[str, Any]:
    """The model's parameters (see the module docstring) from ``pixels``' output."""
    nb, nc = len(EDGES), ROWS * COLS
    b = np.searchsorted(np.asarray(EDGES), px["m"], side="right") - 1
    tab = {k: np.zeros((nb, nc)) for k in ("gain", "sigma_along", "sigma_across", "p_zero")}
    counts = np.zeros((nb, nc), np.int64)
    zs = []
    for i in range(nb):
        inb = b == i
        ok = inb & ~px["zero"]
        pooled = (*_robust(px["m"][ok], px["a"][ok], px["c"][ok]),
                  float(px["zero"][inb].mean()))
        for j in range(nc):
            sel = inb & (px["cell"] == j)
            counts[i, j] = sel.sum()
            okc = sel & ~px["zero"]
            vals = pooled
            if okc.sum() >= MIN_PIXELS:
                vals = (*_robust(px["m"][okc], px["a"][okc], px["c"][okc]),
                        float(px["zero"][sel].mean()))
            for k, v in zip(tab, vals, strict=True):
                tab[k][i, j] = v
            if okc.any():
                g, sa, sc = vals[:3]
                zs += [(px["a"][okc] - g * px["m"][okc]) / sa, px["c"][okc] / sc]
    z = np.abs(np.concatenate(zs))
    q = np.quantile(z, PROBS)
    q[0] = 0.0
    return {"grid": [ROWS, COLS], "magnitude_edges": list(EDGES), "counts": counts,
            **tab, "tail": {"probs": list(PROBS), "quantiles": q},
            "sky": {"p_border": float(px["sky_on"].mean()),
                    "gain": float(np.median(px["sky_r"])) if px["sky_r"].size else 1.0}}


def _fmt(x: Any) -> str:
    a = np.asarray(x)
    if a.ndim == 0:
        return f"{a.item():.5g}" if a.dtype.kind == "f" else str(a.item())
    if a.ndim == 1:
        return "[" + ", ".join(_fmt(v) for v in a) + "]"
    return "[\n" + ",\n".join("  " + _fmt(r) for r in a) + ",\n]"


def to_toml(p: dict[str, Any], command: str, pairs: int) -> str:
    lines = [f"# Made by `{command}` ({pairs} picture pairs): do not edit by hand.",
             "# bee_sitl.camera.noise.FlowNoise: the 80x60 default DIS estimator's error",
             "# against geometric flow. Tables are [magnitude bin][cell]; cell = row * cols + col",
             "# of the image cut into grid = [rows, cols]; bins by |g| / f (rad/s) from",
             "# magnitude_edges (lower edges, the last open). sigma_* in rad/s (flow / f);",
             "# tail: |z| quantiles of the standardised residual at probs; counts: pixels fitted",
             "# (a cell under 400 takes its bin's pooled fit).", ""]
    for k in ("grid", "magnitude_edges", "gain", "sigma_along", "sigma_across", "p_zero",
              "counts"):
        lines.append(f"{k} = {_fmt(p[k])}")
    for sec in ("tail", "sky"):
        lines += ["", f"[{sec}]"] + [f"{k} = {_fmt(v)}" for k, v in p[sec].items()]
    return "\n".join(lines) + "\n"


def modelled(data: list[tuple[np.ndarray, ...]], noise: Any, f: float, H: int, W: int,
             seed: int) -> list[np.ndarray]:
    """geometric + FlowNoise(scale 1), as (P, 2, N) px/s flows, one a flight."""
    from bee_sitl.camera import observation

    rng = np.random.default_rng(seed)
    out = []
    for truth, *_ in data:
        res = np.empty_like(truth)
        obs = np.empty((3, H * W), np.float32)
        for i, g in enumerate(truth):
            observation(g.astype(np.float64), f, False, obs)
            o = noise.apply(obs.reshape(3, H, W), rng, 1.0).reshape(3, -1)
            res[i] = o[0] * f * o[1:]
        out.append(res)
    return out


def compare(flights: list[fe.Flight], data: list[tuple[np.ndarray, ...]],
            model: list[np.ndarray], f: float) -> tuple[dict[str, Any], ...]:
    """flow_estimation.Stats summaries, and relative EPE quantiles per magnitude bin and
    grid row, of the estimate and of the model."""
    sums, extra, rels = [], [], []
    for which in (1, None):
        st, per, rel = fe.Stats(), {}, []
        for fl, (truth, est, _, ks), mod in zip(flights, data, model, strict=True):
            e = est if which == 1 else mod
            masks = {k: v[ks] for k, v in fl.masks.items()}
            st.add(e, truth, masks, f)
            g = np.hypot(truth[:, 0], truth[:, 1]) / f
            r = np.hypot(*(e - truth).transpose(1, 0, 2)) / np.maximum(g * f, 1e-12)
            ok = masks["all"] & (g > fe.REL_FLOOR)
            H, W = 60, 80
            row = np.broadcast_to(np.repeat(np.arange(ROWS), H // ROWS * W), g.shape)
            b = np.searchsorted(np.asarray(EDGES), g, side="right") - 1
            rel.append(r[ok])
            for key, lab in ((b, "|g|/f >= {}"), (row, "row {}")):
                for i in np.unique(key[ok]):
                    name = lab.format(EDGES[i] if "g" in lab else i)
                    per.setdefault(name, []).append(r[ok & (key == i)])
        sums.append(st.summary())
        extra.append({k: np.concatenate(v) for k, v in sorted(per.items())})
        rels.append(np.concatenate(rel))
    return sums[0], sums[1], extra[0], extra[1], rels[0], rels[1]


def report(real: dict[str, Any], mod: dict[str, Any], xr: dict[str, np.ndarray],
           xm: dict[str, np.ndarray]) -> str:
    lines = ["| relative EPE, median / p90 | estimator | model |", "|---|---:|---:|"]
    for r in fe.REGIONS:
        lines.append(f"| {r} | " + " | ".join(
            f"{100 * s[r]['rel_median']:.0f} / {100 * s[r]['rel_p90']:.0f} %"
            for s in (real, mod)) + " |")
    for k in xr:
        lines.append(f"| {k} ({xr[k].size} px) | " + " | ".join(
            f"{100 * np.median(x[k]):.0f} / {100 * np.quantile(x[k], 0.9):.0f} %"
            if k in x and x[k].size else "-" for x in (xr, xm)) + " |")
    lines.append("| EPE px/s, all | " + " | ".join(
        f"{s['all']['epe_median']:.1f} / {s['all']['epe_p90']:.1f}" for s in (real, mod)) + " |")
    lines.append("| angle deg, all | " + " | ".join(
        f"{s['all']['ang_median']:.1f} / {s['all']['ang_p90']:.1f}" for s in (real, mod)) + " |")
    for k in ("solid_zeroed", "sky_nonzero", "open_sky_nonzero"):
        lines.append(f"| {k.replace('_', ' ')} | " + " | ".join(
            f"{100 * s[k]:.1f} %" for s in (real, mod)) + " |")
    return "\n".join(lines)


def apply_time(noise: Any, truth: np.ndarray, f: float) -> float:
    """µs per apply() at 80x60, best of 3 windows."""
    from bee_sitl.camera import observation

    obs = np.empty((3, 4800), np.float32)
    observation(truth.astype(np.float64), f, False, obs)
    frame, rng = obs.reshape(3, 60, 80), np.random.default_rng(0)
    return 1e6 / fe.best_rate(lambda i: noise.apply(frame, rng, 1.0), 0.5)


def figure(path: Path, rr: np.ndarray, rm: np.ndarray, xr: dict[str, np.ndarray],
           xm: dict[str, np.ndarray]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bins = np.logspace(-3, 1, 81)
    keys = [k for k in xr if k.startswith("|g|")]
    fig, axes = plt.subplots(1, 1 + len(keys), figsize=(3.2 * (1 + len(keys)), 3.0),
                             sharey=True)
    for ax, k in zip(axes, ["all", *keys], strict=True):
        a, b = (rr, rm) if k == "all" else (xr[k], xm.get(k, np.zeros(0)))
        ax.hist(np.clip(a, 1e-3, 10), bins, density=True, histtype="step", label="estimator")
        ax.hist(np.clip(b, 1e-3, 10), bins, density=True, histtype="step", label="model")
        ax.set(xscale="log", title=k, xlabel="|e - g| / |g|")
    axes[0].legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="1 episode a tunnel, every 4th pair")
    ap.add_argument("--episodes", type=int, default=None, help="test episodes a tunnel (2)")
    ap.add_argument("--stride", type=int, default=None, help="every n-th pair (2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--write", action="store_true", help=f"write {TOML.name}")
    ap.add_argument("--figure", type=Path, default=None)
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    t0 = time.perf_counter()
    flights = fe.record(args.episodes or (1 if args.quick else 2), args.seed)
    for fl in flights:
        fe.add_truth(fl)
    data = collect(flights, args.stride or (4 if args.quick else 2))
    pairs = sum(d[0].shape[0] for d in data)
    from bee_sitl.camera import Pinhole
    from bee_sitl.camera.noise import FlowNoise

    f, (H, W) = Pinhole(80, 60, 120.0).f, (60, 80)
    print(f"{len(flights)} flights, {pairs} pairs estimated ({time.perf_counter() - t0:.0f} s)")
    params = fit(pixels(data, f, H, W))
    print(f"fitted ({time.perf_counter() - t0:.0f} s)")
    if args.write:
        cmd = "python benchmarks/flow_noise.py --write" + (" --quick" if args.quick else "")
        TOML.write_text(to_toml(params, cmd, pairs))
        print(f"wrote {TOML}")
        noise = FlowNoise.load(TOML)
    else:
        import tomllib

        noise = FlowNoise(tomllib.loads(to_toml(params, "", pairs)))
    real, mod, xr, xm, rr, rm = compare(flights, data, modelled(data, noise, f, H, W,
                                                                args.seed), f)
    print("\nthe estimator and geometric + FlowNoise(scale 1), against geometric\n")
    print(report(real, mod, xr, xm))
    us = apply_time(noise, data[0][0][len(data[0][0]) // 2], f)
    print(f"\napply() at 80x60, one core: {us:.0f} µs ({time.perf_counter() - t0:.0f} s)")
    if args.figure:
        figure(args.figure, rr, rm, xr, xm)


if __name__ == "__main__":
    main()
