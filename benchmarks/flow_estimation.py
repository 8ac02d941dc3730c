"""Image flow against the geometric truth: the error, measured, and the throughput, one core.

Run: python benchmarks/flow_estimation.py [--quick] [--episodes 2] [--seed 0]
                                          [--json runs/flow_estimation.json] [--figures docs/img]
1. Flights: shipped robust agent 0 flies geometric flow through tunnels 1-6 (--episodes test
   episodes each, seeded as `bee-sitl eval` seeds them), keeping every step's position,
   velocity, attitude and body rates: the replay has the airframe's real tilt and rates.
2. Replay: each consecutive pair of states gives two pictures (sensor noise seeded per flight)
   and an estimate derotated with the mean of the two steps' gyro rates, held against the
   geometric flow at the newer state. The estimate spans the 50 ms period, the truth is the
   newer instant; the "ideal" row (each pixel's exact displacement over the period, from its
   ray-cast hit seen from the older pose, derotated the same way) is the error that mismatch
   alone makes. Errors: end-point error |e - g| in px/s at 80x60 (f = 23.1 px); relative EPE
   |e - g| / |g| only where |g| > 0.1 f (0.1 rad/s); angular error (deg) between e and g where
   both are non-zero (the observation's direction channels). Median / p90 per region of the
   truth's hits: "all" non-sky pixels; "edges": non-sky pixels with a non-sky 8-neighbour of
   another hit code or of a planar depth > 20 % apart (a sky neighbour makes no edge); off
   the edges, floor, walls (wall segments and baffle faces), columns. Textureless rule: share
   of sky pixels given a non-zero flow (all sky; open sky: no surface within 2 px) and of
   non-sky pixels zeroed. 80x60 (scale 1) and 320x240 pooled to 80x60 (scale 4).
3. Throughput on one core (pinned), best of 3: pictures/s at 80x60 (target >= 5,000) and with
   supersample 2; flows/s of each estimator; env steps/s at 80x60 (random actions, no policy)
   with image flow for each 80x60 estimator (target >= 1,000) and with geometric flow.
4. Figures: flow_estimation.png (one frame: picture, geometric and estimated flow, error) and
   flow_error_contrast.png (relative EPE against the texture's contrast, 80x60 default).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

import tunnels
from tunnels import FLOOR, SKY, Tunnel

AGENT = Path(__file__).resolve().parents[1] / "bee_sitl/agents/robust/agent0.zip"
DT = 0.05  # s: bee_sitl.task.Task.dt, the period between pictures
REL_FLOOR = 0.1  # rad/s: relative EPE only where |truth| / f exceeds it
DEPTH_JUMP = 0.2  # neighbours' planar depths this far apart (relative) make an edge
REGIONS = ("all", "floor", "walls", "columns", "edges")
BINS = {"epe": (-3.0, 4.0, 2800), "rel": (-4.0, 2.0, 2400), "ang": (0.0, 180.0, 3600)}
OPENCV = {"patch_stride": 0, "iterations": 0}  # a DIS preset exactly as OpenCV makes it
DEFAULT = "dis ultrafast, stride 5, 16 it (default)"  # EstimatorConfig()'s
ESTIMATORS = ((DEFAULT, {}), ("dis ultrafast", {"preset": "ultrafast", **OPENCV}),
              ("dis fast", {"preset": "fast", **OPENCV}),
              ("dis medium", {"preset": "medium", **OPENCV}),
              ("farneback", {"method": "farneback"}))
IDEAL = "ideal: exact displacement over the period, derotated"
CONTRASTS = (0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0)


@dataclasses.dataclass
class Flight:
    tunnel: Tunnel
    seed: int
    pos: np.ndarray  # (T, 3) NED
    vel: np.ndarray  # (T, 3)
    R: np.ndarray  # (T, 3, 3) R_world_from_body
    rates: np.ndarray  # (T, 3) FRD rad/s
    truth: Any = None  # (T, 2, N) float32 geometric flow
    ideal: Any = None  # (T, 2, N) exact displacement over the period before, derotated
    masks: Any = None  # region (and "sky", "open sky") -> (T, N) bool


def record(episodes: int, seed: int) -> list[Flight]:
    """Agent 0 on geometric flow, tunnels 1-6, every step's state kept."""
    from bee_sitl.env import BeeTunnelEnv
    from bee_sitl.learning.actors import load_actor
    from bee_sitl.learning.checkpoint import env_kwargs
    from bee_sitl.learning.evaluate import episode_seed

    actor = load_actor(AGENT)
    flights = []
    for ti, name in enumerate(tunnels.parse_spec("1-6")):
        env = BeeTunnelEnv(tunnels=[name], spawn="test", **env_kwargs(actor.meta))
        for k in range(episodes):
            es = episode_seed(seed, ti, k)
            obs, _ = env.reset(seed=es, options={"tunnel": name})
            rows, done = [], False
            while True:
                s = env.quad.state
                rows.append((s.position.copy(), s.velocity.copy(), s.R_world_from_body.copy(),
                             s.body_rates.copy()))
                if done:
                    break
                obs, _, term, trunc, _ = env.step(actor(obs[None], env.target[None])[0])
                done = term or trunc
            flights.append(Flight(env.tunnel, es, *(np.array(c) for c in zip(*rows, strict=True))))
    return flights


def _neighbours(a: np.ndarray, r: int, fill: float) -> Any:
    """The (2r + 1)² - 1 shifted copies of (T, H, W) ``a``, padded with ``fill``."""
    _, H, W = a.shape
    p = np.pad(a, ((0, 0), (r, r), (r, r)), constant_values=fill)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dy or dx:
                yield p[:, r + dy:r + dy + H, r + dx:r + dx + W]


def add_truth(fl: Flight) -> None:
    """Geometric flow, the ideal period displacement and the region masks at every state."""
    from bee_sitl.camera import R_BODY_FROM_CAM, CameraConfig, FlowCamera, rotational_flow

    cam = FlowCamera(CameraConfig())
    frames = [cam.render(fl.tunnel, p, R, v) for p, v, R in zip(fl.pos, fl.vel, fl.R, strict=True)]
    T, (H, W) = len(frames), cam.shape
    hit, depth = np.array([f.hit for f in frames]), np.array([f.depth for f in frames])
    fl.truth = np.array([f.flow.reshape(2, -1) for f in frames], np.float32)
    fl.ideal = fl.truth.copy()
    for k in range(1, T):  # newer pixel -> its hit -> the older pose's pixel, derotated
        R1, R0 = fl.R[k] @ R_BODY_FROM_CAM, fl.R[k - 1] @ R_BODY_FROM_CAM
        x = (fl.pos[k] + frames[k].range.reshape(-1, 1) * cam.rays @ R1.T - fl.pos[k - 1]) @ R0
        d = np.array([cam.u - cam.f * x[:, 0] / x[:, 2], cam.v - cam.f * x[:, 1] / x[:, 2]]) / DT
        rotational_flow(cam.u, cam.v, cam.f,
                        R_BODY_FROM_CAM.T @ (0.5 * (fl.rates[k - 1] + fl.rates[k])), d)
        fl.ideal[k] = np.where(hit[k].ravel() != SKY, d, 0.0)
    solid = hit != SKY
    edge = np.zeros_like(solid)
    for hq, dq in zip(_neighbours(hit, 1, SKY), _neighbours(depth, 1, 1.0), strict=True):
        edge |= (hq != SKY) & ((hq != hit) | (np.abs(dq - depth)
                                               > DEPTH_JUMP * np.minimum(dq, depth)))
    edge &= solid
    open_sky = ~solid
    for hq in _neighbours(hit, 2, SKY):
        open_sky &= hq == SKY
    nseg = fl.tunnel.primitives.segments.shape[0]
    m = {"all": solid, "edges": edge, "floor": (hit == FLOOR) & ~edge,
         "walls": (hit >= 1) & (hit <= nseg) & ~edge, "columns": (hit > nseg) & ~edge,
         "sky": ~solid, "open sky": open_sky}
    fl.masks = {k: v.reshape(T, H * W) for k, v in m.items()}


class Stats:
    """Histograms of one estimator's errors per region; medians and p90s read off them."""

    def __init__(self) -> None:
        self.h = {(r, k): np.zeros(BINS[k][2], np.int64) for r in REGIONS for k in BINS}
        self.n = np.zeros(6, np.int64)  # sky, its non-zero; open sky, its; non-sky, its zeroed

    def _bin(self, key: str, x: np.ndarray) -> np.ndarray:
        lo, hi, n = BINS[key]
        x = x if key == "ang" else np.log10(np.maximum(x, 1e-30))
        return np.clip(((x - lo) / (hi - lo) * n).astype(np.int64), 0, n - 1)

    def add(self, est: np.ndarray, truth: np.ndarray, masks: dict[str, np.ndarray],
            f: float) -> None:
        """est, truth: (P, 2, N) px/s; masks: (P, N) per region."""
        g, e = np.hypot(truth[:, 0], truth[:, 1]), np.hypot(est[:, 0], est[:, 1])
        epe = np.hypot(est[:, 0] - truth[:, 0], est[:, 1] - truth[:, 1])
        both = (g > 0) & (e > 0)
        cos = (est * truth).sum(axis=1) / np.where(both, e * g, 1.0)
        values = {"epe": (epe, True), "rel": (epe / np.maximum(g, 1e-12), g > REL_FLOOR * f),
                  "ang": (np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))), both)}
        for r in REGIONS:
            for k, (x, ok) in values.items():
                self.h[r, k] += np.bincount(self._bin(k, x[masks[r] & ok]), minlength=BINS[k][2])
        for i, (name, bad) in enumerate((("sky", e > 0), ("open sky", e > 0), ("all", e == 0))):
            self.n[2 * i:2 * i + 2] += masks[name].sum(), (masks[name] & bad).sum()

    def quantile(self, region: str, key: str, q: float) -> float:
        h = self.h[region, key]
        if h.sum() == 0:
            return float("nan")
        lo, hi, n = BINS[key]
        x = lo + (int(np.searchsorted(np.cumsum(h), q * h.sum())) + 0.5) * (hi - lo) / n
        return float(x if key == "ang" else 10.0 ** x)

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {r: {"pixels": int(self.h[r, "epe"].sum()), **{
            f"{k}_{q}": self.quantile(r, k, p) for k in BINS
            for q, p in (("median", 0.5), ("p90", 0.9))}} for r in REGIONS}
        n = self.n
        for i, key in enumerate(("sky_nonzero", "open_sky_nonzero", "solid_zeroed")):
            out[key] = float(n[2 * i + 1] / max(n[2 * i], 1))
        return out


def camera_config(scale: int, derotate: bool = True, **estimator: Any) -> Any:
    """An image camera with ``estimator``'s fields over EstimatorConfig's defaults."""
    from bee_sitl.camera import CameraConfig

    return CameraConfig(source="image", estimator={"scale": scale, "derotate": derotate,
                                                   **estimator})


def label(scale: int, name: str) -> str:
    size = "80x60" if scale == 1 else f"{80 * scale}x{60 * scale}>80x60"
    return f"{size} {name}"


def pictures(fl: Flight, scale: int, ks: np.ndarray | None = None,
             tunnel: Tunnel | None = None) -> list[Any]:
    """The flight's pictures at ``scale`` (only those the pairs (k - 1, k) of ``ks`` need)."""
    from bee_sitl.camera.picture import PictureCamera

    cam, rng = PictureCamera(camera_config(scale)), np.random.default_rng([fl.seed, scale])
    need = set(range(len(fl.pos))) if ks is None else set(ks) | set(ks - 1)
    return [cam.picture(tunnel or fl.tunnel, fl.pos[k], fl.R[k], rng) if k in need else None
            for k in range(len(fl.pos))]


def estimate(est: Any, pics: list[Any], fl: Flight, ks: np.ndarray) -> np.ndarray:
    """(P, 2, N) estimated flow of the pairs (k - 1, k), derotated with the mean rates."""
    r = fl.rates
    return np.array([est.flow(pics[k - 1], pics[k], DT, 0.5 * (r[k - 1] + r[k])) for k in ks])


def replay(flights: list[Flight], scale: int, configs: list[tuple[str, Any]], stride: int,
           tunnel: Any = None) -> dict[str, Stats]:
    """Each estimator of ``configs`` (label, CameraConfig) on every flight's pairs at
    ``scale``, every ``stride``-th; ``tunnel(flight)``: the tunnel its pictures are of."""
    from bee_sitl.camera.estimate import FlowEstimator

    stats = {name: Stats() for name, _ in configs}
    ests = [(name, FlowEstimator(c)) for name, c in configs]
    f = ests[0][1].pinhole.f
    for fl in flights:
        ks = np.arange(1, len(fl.pos), stride)
        masks, truth = {k: v[ks] for k, v in fl.masks.items()}, fl.truth[ks]
        pics = pictures(fl, scale, ks, tunnel(fl) if tunnel else None)
        for name, est in ests:
            stats[name].add(estimate(est, pics, fl, ks), truth, masks, f)
        if scale == 1 and tunnel is None:
            stats.setdefault(IDEAL, Stats()).add(fl.ideal[ks], truth, masks, f)
    return stats


def contrast_sweep(flights: list[Flight], contrasts: tuple[float, ...], stride: int
                   ) -> dict[str, dict[str, float]]:
    """Relative EPE (all non-sky pixels) and the zeroed share at 80x60, default estimator."""
    out = {}
    for c in contrasts:
        def tunnel(fl: Flight, c: float = c) -> Tunnel:
            return dataclasses.replace(fl.tunnel, texture=dataclasses.replace(
                fl.tunnel.texture, contrast=c))
        s = replay(flights, 1, [("", camera_config(1))], stride, tunnel)[""].summary()
        out[f"{c:g}"] = {"rel_median": s["all"]["rel_median"], "rel_p90": s["all"]["rel_p90"],
                         "solid_zeroed": s["solid_zeroed"]}
    return out


def best_rate(fn: Any, seconds: float, repeats: int = 3) -> float:
    """Calls of ``fn(i)`` a second, best of ``repeats`` windows of ``seconds``."""
    fn(0)
    best = 0.0
    for _ in range(repeats):
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            n += 1
            fn(n)
        best = max(best, n / (time.perf_counter() - t0))
    return best


def throughput(fl: Flight, seconds: float) -> dict[str, float]:
    from bee_sitl.camera.estimate import FlowEstimator
    from bee_sitl.camera.picture import PictureCamera
    from bee_sitl.env import BeeTunnelEnv

    out, rng, T = {}, np.random.default_rng(0), len(fl.pos)
    for ss in (1, 2):
        cam = PictureCamera(dataclasses.replace(camera_config(1), picture={"supersample": ss}))
        out[f"pictures/s 80x60 supersample {ss}"] = best_rate(
            lambda i, cam=cam: cam.picture(fl.tunnel, fl.pos[i % T], fl.R[i % T], rng), seconds)
    for scale in (1, 4):
        pics = pictures(fl, scale)
        for name, e in ESTIMATORS:
            est = FlowEstimator(camera_config(scale, **e))
            out[f"flows/s {label(scale, name)}"] = best_rate(
                lambda i, est=est, pics=pics: est.flow(pics[i % (T - 1)], pics[i % (T - 1) + 1],
                                                       DT, fl.rates[i % (T - 1) + 1]), seconds / 2)
    actions = np.random.default_rng(0).uniform(-1, 1, (4096, 2)).astype(np.float32)
    cams = [(label(1, name), {"source": "image", "estimator": e}) for name, e in ESTIMATORS]
    cams.append(("geometric flow", {"source": "geometric"}))
    for name, camera in cams:
        env = BeeTunnelEnv(camera=camera)
        env.reset(seed=0)

        def step(i: int, env: BeeTunnelEnv = env) -> None:
            _, _, term, trunc, _ = env.step(actions[i % len(actions)])
            if term or trunc:
                env.reset(seed=i)
        out[f"env steps/s {name}"] = best_rate(step, 2 * seconds)
    return out


def figures(flights: list[Flight], sweep: dict[str, dict[str, float]], folder: Path) -> None:
    import matplotlib.pyplot as plt

    from bee_sitl.camera.estimate import FlowEstimator
    from bee_sitl.viz.plots import draw_flow, save

    fl = max(flights, key=lambda f: f.masks["columns"].sum())  # the most column in view
    k = int(np.argmax(fl.masks["columns"].sum(axis=1)[1:])) + 1
    est = FlowEstimator(camera_config(1))
    pics = pictures(fl, 1, np.array([k]))
    e = estimate(est, pics, fl, np.array([k]))[0].reshape(2, 60, 80)
    g = fl.truth[k].reshape(2, 60, 80)
    fig, axes = plt.subplots(1, 4, figsize=(19, 3.4))
    axes[0].imshow(pics[k], cmap="gray", vmin=0, vmax=255)
    axes[0].set_title(f"picture, tunnel {fl.tunnel.name}, step {k}")
    top = np.percentile(np.hypot(*g), 99) / est.pinhole.f
    for ax, flow, title in ((axes[1], g, "geometric flow (truth)"),
                            (axes[2], e, "estimated: the default DIS, derotated")):
        draw_flow(ax, flow, est.pinhole.f)
        ax.images[0].set_clim(0, top)
        ax.set_title(title)
    im = axes[3].imshow(np.hypot(*(e - g)) / est.pinhole.f, cmap="magma", vmin=0, vmax=top)
    plt.colorbar(im, ax=axes[3], fraction=0.035, label="|e - g| / f  [rad/s]")
    axes[3].set_title("end-point error")
    axes[0].set_axis_off(), axes[3].set_axis_off()
    save(fig, folder / "flow_estimation.png")
    c = [float(x) for x in sweep]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for key, style, name in (("rel_median", "o-", "median"), ("rel_p90", "s--", "p90"),
                             ("solid_zeroed", "^:", "non-sky pixels zeroed")):
        ax.plot(c, [100 * v[key] for v in sweep.values()], style, label=name)
    ax.set(xlabel="texture contrast", ylabel="relative EPE; share zeroed [%]", yscale="log",
           title="80x60, default DIS: error against texture contrast")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    save(fig, folder / "flow_error_contrast.png")


def tables(acc: dict[str, dict[str, Any]]) -> str:
    lines = []
    for key, title, fmt, mul in (
            ("epe", "end-point error, px/s (80x60 pixels, f = 23.1 px)", "{:.2f}", 1),
            ("rel", f"relative EPE, % (where |truth| > {REL_FLOOR} f)", "{:.0f}", 100),
            ("ang", "angular error, deg (where both are non-zero)", "{:.1f}", 1)):
        lines += [f"\n{title}: median / p90\n", "| estimator | " + " | ".join(REGIONS) + " |",
                  "|---|" + "---:|" * len(REGIONS)]
        lines += [f"| {name} | " + " | ".join(" / ".join(
            fmt.format(mul * s[r][f"{key}_{q}"]) for q in ("median", "p90")) for r in REGIONS)
            + " |" for name, s in acc.items()]
    lines += ["\ntextureless rule\n", "| estimator | sky non-zero | open sky non-zero | "
              "non-sky zeroed |", "|---|---:|---:|---:|"]
    lines += [f"| {n} | {100 * s['sky_nonzero']:.1f} % | {100 * s['open_sky_nonzero']:.1f} % "
              f"| {100 * s['solid_zeroed']:.1f} % |" for n, s in acc.items() if n != IDEAL]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="about 30 s: fewer pairs and configs")
    ap.add_argument("--episodes", type=int, default=None, help="test episodes a tunnel (2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=Path("runs/flow_estimation.json"))
    ap.add_argument("--figures", type=Path, default=Path("docs/img"))
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    q, t0 = args.quick, time.perf_counter()
    flights = record(args.episodes or (1 if q else 2), args.seed)
    for fl in flights:
        add_truth(fl)
    pairs = sum(len(f.pos) - 1 for f in flights)
    print(f"{len(flights)} flights, {pairs} pairs of states ({time.perf_counter() - t0:.0f} s)")
    acc: dict[str, dict[str, Any]] = {}
    for scale, ests, stride in ((1, ESTIMATORS, 6 if q else 1),
                                (4, ESTIMATORS[::2] if q else ESTIMATORS, 16 if q else 3)):
        configs = [(label(scale, name), camera_config(scale, **e)) for name, e in ests]
        if scale == 1:
            configs.append(("80x60 default, not derotated", camera_config(1, derotate=False)))
        acc.update({k: s.summary() for k, s in replay(flights, scale, configs, stride).items()})
        print(f"scale {scale}: every {stride} pair(s) ({time.perf_counter() - t0:.0f} s)")
    print(tables(acc))
    sweep = contrast_sweep(flights, CONTRASTS[::2] if q else CONTRASTS, 8 if q else 2)
    print("\nrelative EPE against texture contrast (80x60, default DIS, all non-sky)\n\n"
          "| contrast | median | p90 | non-sky zeroed |\n|---:|---:|---:|---:|")
    for c, v in sweep.items():
        print(f"| {c} | {100 * v['rel_median']:.0f} % | {100 * v['rel_p90']:.0f} % "
              f"| {100 * v['solid_zeroed']:.1f} % |")
    figures(flights, sweep, args.figures)
    rates = throughput(flights[0], 0.25 if q else 1.0)
    targets = {"pictures/s 80x60 supersample 1": 5000, f"env steps/s {label(1, DEFAULT)}": 1000}
    print("\nthroughput, one core, best of 3\n\n| what | per second | target |\n|---|---:|---|")
    for k, v in rates.items():
        t = targets.get(k)  # the targets are the default estimator's
        verdict = "" if t is None else f">= {t:,}: {'target met' if v >= t else 'not met'}"
        print(f"| {k} | {v:,.0f} | {verdict} |")
    from bee_sitl.jsonfile import write_json

    write_json(args.json, {"quick": q, "seed": args.seed, "pairs": pairs,
                           "rel_floor_rad_s": REL_FLOOR, "depth_jump": DEPTH_JUMP,
                           "accuracy": acc, "contrast": sweep, "throughput": rates,
                           "targets": targets})
    print(f"\nwrote {args.json}, {args.figures}/flow_estimation.png and "
          f"flow_error_contrast.png ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
