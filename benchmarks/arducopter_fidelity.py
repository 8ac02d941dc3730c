"""Airframe fidelity against the real ArduCopter firmware's GUIDED velocity response.

Run: python benchmarks/arducopter_fidelity.py [--airframe quad450] [--plot docs/img/fidelity.png]

Replays the setpoint schedule of benchmarks/reference/arducopter-guided-velocity.csv (ArduCopter
4.8.0-dev SITL, stock parameters; see its README) through ``vehicle.Quadrotor`` at 20 Hz and
prints, beside the firmware's: the forward 0 -> 2 m/s step's 90 % time and overshoot, and the
RMS horizontal-velocity difference over the whole schedule and over its policy-like part
(t >= 15 s). Targets (issue): 90 % time within +-10 % of the firmware's, overshoot within 2
points, RMS <= 0.10 m/s on both parts. ``--airframe all`` compares every parameter set.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run by path from anywhere, like the other benchmarks
    sys.path.insert(0, str(ROOT))

from vehicle import Quadrotor, load_params  # noqa: E402
from vehicle.airframe.params import PARAMS_DIR  # noqa: E402
from vehicle.airframe.replay import POLICY_LIKE_FROM, Fidelity, Recording, fidelity  # noqa: E402

REFERENCE = ROOT / "benchmarks" / "reference" / "arducopter-guided-velocity.csv"
RMS_TARGET = 0.10  # m/s
RISE_TOLERANCE = 0.10  # fraction of the firmware's 90 % time
OVERSHOOT_TOLERANCE = 0.02  # 2 percentage points


def verdict(f: Fidelity) -> dict[str, bool]:
    """Each target of the issue, met or not."""
    return {
        "90 % time": abs(f.rise_90 - f.reference_rise_90) <= RISE_TOLERANCE * f.reference_rise_90,
        "overshoot": abs(f.overshoot - f.reference_overshoot) <= OVERSHOOT_TOLERANCE,
        "RMS all": f.rms_all <= RMS_TARGET,
        "RMS policy-like": f.rms_policy_like <= RMS_TARGET,
    }


def report(name: str, f: Fidelity) -> str:
    ok = verdict(f)
    mark = {k: "ok" if v else "MISSED" for k, v in ok.items()}
    return (f"{name:<18} 90 % in {f.rise_90:.2f} s (firmware {f.reference_rise_90:.2f} s, "
            f"{mark['90 % time']}), overshoot {100 * f.overshoot:.1f} % (firmware "
            f"{100 * f.reference_overshoot:.1f} %, {mark['overshoot']}); RMS |dv| "
            f"{f.rms_all:.3f} m/s over the whole schedule ({mark['RMS all']}), "
            f"{f.rms_policy_like:.3f} m/s for t >= {POLICY_LIKE_FROM:g} s "
            f"({mark['RMS policy-like']}); target <= {RMS_TARGET:g} m/s")


def plot(reference: Recording, responses: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    for i, (ax, axis) in enumerate(zip(axes, ("north (vx)", "east (vy)"), strict=True)):
        ax.step(reference.t, reference.setpoint[:, i], where="post", color="0.6", lw=1,
                label="setpoint (20 Hz)")
        ax.plot(reference.t, reference.velocity[:, i], color="k", lw=3.0, alpha=0.45,
                label="ArduCopter 4.8 firmware (SITL)")
        for (name, r), color in zip(responses.items(), ("tab:blue", "tab:orange", "tab:green"),
                                    strict=False):
            ax.plot(r.t, r.velocity[:, i], color=color, lw=1.1, label=f"bee-sitl {name}")
        ax.axvline(POLICY_LIKE_FROM, color="0.8", ls=":")
        ax.set_ylabel(f"velocity {axis} [m/s]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[0].set_title("GUIDED velocity setpoints: the firmware's response and ours "
                      f"(policy-like target from t = {POLICY_LIKE_FROM:g} s)")
    axes[1].set_xlabel("t [s]")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--airframe", default="quad450",
                    help="parameter set (name or .parm path), or 'all' (default: quad450)")
    ap.add_argument("--plot", type=Path, help="write the figure here (PNG)")
    args = ap.parse_args()
    names = sorted(p.stem for p in PARAMS_DIR.glob("*.parm")) if args.airframe == "all" \
        else [args.airframe]
    reference = Recording.read(REFERENCE)
    responses, met = {}, True
    for name in names:
        f, response = fidelity(Quadrotor(load_params(name)), reference)
        responses[name] = response
        print(report(name, f))
        met &= all(verdict(f).values()) or name != "quad450"
    if args.plot:
        print(f"wrote {plot(reference, responses, args.plot)}")
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
