"""Airframe throughput: JSBSim quad450 + flight controller flying the velocity step test, one core.

Run: python benchmarks/airframe.py [--repeat N] [--breakdown] [--plot docs/img/step_response.png]

Times what a Gymnasium env step costs the airframe while flying the 0 -> 2 m/s forward step:
``advance(0.05)`` alone (13 physics steps at 260 Hz with the in-FCS control loops, plus the
Python supervisor), and a whole env-like step (``set_velocity_target`` + ``advance(0.05)`` +
reading ``state``). Target (issue):
>= 500x real time, i.e. <= 100 us per 50 ms of flight. Also prints the step-response figures
the tests check, and with ``--breakdown`` where the time goes.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run by path from anywhere, like the other benchmarks
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from vehicle import Quadrotor  # noqa: E402
from vehicle.airframe.steptest import StepLog, fly_step, step_metrics  # noqa: E402

PERIOD = 0.05  # s, the env's control period
# The ArduCopter firmware's recorded step (benchmarks/reference, arducopter_fidelity.py).
FIRMWARE_RISE_90, FIRMWARE_OVERSHOOT = 1.24, 0.002
STEPS = [("forward 2 m/s", (2.0, 0.0), 0.0), ("sideways 2 m/s", (0.0, 2.0), 0.0),
         ("heading frame, yaw 30 deg", (2.0, 0.0), math.radians(30.0))]


def pin_one_core() -> str:
    """Run on a single CPU so the number is a one-core number."""
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu}"
    except (AttributeError, OSError):
        return "not pinned (no sched_setaffinity)"


def time_step_test(q: Quadrotor, repeat: int, read_state: bool,
                   seconds: float = 3.0) -> list[float]:
    """Microseconds of wall time per 50 ms of flight, one value per repetition."""
    n = round(seconds / PERIOD)
    out = []
    for _ in range(repeat):
        q.reset(position=(0.0, 0.0, -1.5))
        q.advance(0.5)
        q.set_velocity_target((2.0, 0.0), 1.5)
        t0 = time.perf_counter()
        if read_state:  # what a Gymnasium env step does
            for _ in range(n):
                q.set_velocity_target((2.0, 0.0), 1.5)
                q.advance(PERIOD)
                _ = q.state
        else:
            for _ in range(n):
                q.advance(PERIOD)
        out.append((time.perf_counter() - t0) / n * 1e6)
    return out


def time_run(q: Quadrotor, steps: int = 3000, repeat: int = 7) -> float:
    """Best microseconds per JSBSim run() in the current configuration, flying the step."""
    q.reset(position=(0.0, 0.0, -1.5))
    q.set_velocity_target((2.0, 0.0), 1.5)
    run = q._fdm.run
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(steps):
            run()
        best = min(best, (time.perf_counter() - t0) / steps * 1e6)
    return best


def _per_call(f, n: int = 50000) -> float:
    """Microseconds per call of ``f()``."""
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n * 1e6


def breakdown(q: Quadrotor) -> None:
    """Where one physics step's time goes, by switching JSBSim models off one at a time."""
    fdm = q._fdm
    rows = [("run(): physics + FCS (ground reactions off in the air)", time_run(q))]
    fdm["simulation/models/FGFCS/enabled"] = 0
    rows.append(("run() without the FCS (controller + rotor lag)", time_run(q)))
    fdm["simulation/models/FGFCS/enabled"] = 1
    fdm.contact_horizon = 1e9  # force the ground reactions on
    rows.append(("run() with ground reactions on (8 contacts)", time_run(q)))
    fdm.contact_horizon = q.control_period
    q.reset(position=(0.0, 0.0, -1.5))
    print("\nper physics step (best of 7 x 3000 steps):")
    for label, us in rows:
        print(f"  {label:58s} {us:6.2f} us")
    print(f"  -> flight controller in the FCS: {rows[0][1] - rows[1][1]:.2f} us per step; "
          f"ground contact: {rows[2][1] - rows[0][1]:.2f} us per step")
    t0 = time.perf_counter()
    for _ in range(20000):
        q._state = None
        _ = q.state
    print(f"  state snapshot: {(time.perf_counter() - t0) / 20000 * 1e6:.2f} us")
    t0 = time.perf_counter()
    for _ in range(20000):
        q.set_velocity_target((2.0, 0.0), 1.5)
    print(f"  set_velocity_target: {(time.perf_counter() - t0) / 20000 * 1e6:.2f} us")
    name = "velocities/v-north-fps"
    node = fdm.node(name)
    by_name = min(_per_call(lambda: fdm[name]) for _ in range(5))
    cached = min(_per_call(node.get_double_value) for _ in range(5))
    print(f"  property read by name: {by_name:.3f} us, through a cached node: {cached:.3f} us "
          f"({by_name / cached:.1f}x)")
    t0 = time.perf_counter()
    for _ in range(200):
        q.reset(position=(0.0, 0.0, -1.5))
    print(f"  reset: {(time.perf_counter() - t0) / 200 * 1e6:.0f} us")


def plot(logs: list[tuple[str, StepLog]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    for (label, log), color in zip(logs, ("C0", "C1", "C2"), strict=False):
        target = log.target_ned
        speed = float(np.linalg.norm(target))
        u = target / speed
        along = log.velocity[:, :2] @ u
        track = log.position[:, :2] - log.position[0, :2]
        tilt = np.degrees(np.arccos(np.cos(log.euler[:, 0]) * np.cos(log.euler[:, 1])))
        axes[0, 0].plot(log.t, along, color=color, label=label)
        axes[0, 1].plot(log.t, 100 * (log.position[:, 2] - log.position[0, 2]) * -1, color=color)
        axes[1, 0].plot(log.t, tilt, color=color)
        axes[1, 1].plot(track[:, 1], track[:, 0], color=color)
    axes[0, 0].axhline(2.0, color="k", lw=0.6)
    axes[0, 0].axhline(1.8, color="k", lw=0.6, ls=":")
    axes[0, 0].axhline(2.0 * (1 + FIRMWARE_OVERSHOOT + 0.02), color="r", lw=0.6, ls=":")
    axes[0, 0].axvspan(0.9 * FIRMWARE_RISE_90, 1.1 * FIRMWARE_RISE_90, color="0.9")
    axes[0, 0].set_ylabel("speed along target (m/s)")
    axes[0, 0].legend(loc="lower right", fontsize=8)
    axes[0, 1].axhspan(-5, 5, color="0.9")
    axes[0, 1].set_ylabel("height change (cm)")
    axes[1, 0].set_ylabel("tilt (deg)")
    ray = np.linspace(0.0, 6.0, 2)
    axes[1, 1].plot(ray * math.sin(math.radians(30)), ray * math.cos(math.radians(30)), "k:",
                    lw=0.8, label="30 deg from north")
    axes[1, 1].set_aspect("equal")
    axes[1, 1].set_xlabel("east (m)")
    axes[1, 1].set_ylabel("north (m)")
    axes[1, 1].set_title(f"ground track, {logs[0][1].t[-1]:g} s", fontsize=9)
    axes[1, 1].legend(loc="lower right", fontsize=8)
    axes[1, 0].set_xlabel("time after the step (s)")
    axes[0, 1].set_xlabel("time after the step (s)")
    fig.suptitle("quad450 in JSBSim, ArduCopter's GUIDED velocity path: 0 -> 2 m/s steps at "
                 "1.5 m (the three speed curves overlap)\ngrey: the firmware's 90 % time "
                 "+-10 %; red: its overshoot + 2 points; grey band: +-5 cm", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=100, help="repetitions of the 3 s step")
    parser.add_argument("--breakdown", action="store_true", help="show where the time goes")
    parser.add_argument("--plot", type=Path, default=None, help="write the step-response figure")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")

    print(pin_one_core())
    q = Quadrotor()
    print(f"physics {q.rate_hz:.0f} Hz ({round(PERIOD * q.rate_hz)} JSBSim steps per "
          f"{PERIOD * 1000:.0f} ms), control period {q.control_period * 1000:.0f} ms")
    time_step_test(q, 3, read_state=True)  # warm up
    variants = ((False, "advance(0.05)"), (True, "env step: target+advance+state"))
    samples: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(args.repeat):  # interleaved, so a burst of load on the machine hits both
        for read_state, _label in variants:
            samples[read_state] += time_step_test(q, 1, read_state)
    for read_state, label in variants:
        us = samples[read_state]
        best, median = min(us), statistics.median(us)
        print(f"{label:31s} {best:6.1f} us per 50 ms (median {median:6.1f})  "
              f"real-time factor {50000 / best:5.0f}x (median {50000 / median:5.0f}x)")

    print(f"\nstep responses (sampled every physics step, {q.dt * 1000:.2f} ms):")
    logs = []
    for label, velocity, yaw in STEPS:
        log = fly_step(q, velocity, height=1.5, yaw=yaw, sample=q.dt)
        m = step_metrics(log)
        d = log.position[-1, :2] - log.position[0, :2]
        print(f"  {label:26s} 90 % in {m.rise_time_90:.2f} s, "
              f"overshoot {100 * m.overshoot:4.1f} %, "
              f"height change {100 * m.height_change:.2f} cm, cross-track "
              f"{m.cross_track_speed:.3f} m/s, moved toward "
              f"{math.degrees(math.atan2(d[1], d[0])):.2f} deg")
        logs.append((label, log))
    if args.breakdown:
        breakdown(q)
    if args.plot is not None:
        plot(logs, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
