"""Ground-station connect time: the scripted QGroundControl and MAVProxy against the autopilot.

Run: python benchmarks/gcs_connect.py [--runs N] [--json out.json] [--skip-mavproxy]

- QGC: tests/gcs_qgc.py replays QGroundControl's connect sequence with QGC's own time-outs and
  retries (wall clock; the autopilot runs at speedup 1). Printed: connect time (first HEARTBEAT
  to parameters ready and mission/fence/rally loaded), every retry and time-out, each step's
  duration, and when each fly-view item first had a value. It then stays connected for one
  period of QGC's 10 s stream watchdog, so a missing BATTERY_STATUS/HOME_POSITION shows.
- MAVProxy 1.8.75 (default modules): seconds from start-up and from "Detected vehicle" to
  "Received N parameters", then `wp list`; its whole output is printed.

The autopilot measured is whichever ``vehicle`` package is first on sys.path: to measure
another checkout, run from it with ``PYTHONPATH=<checkout>``; this script never puts its own
checkout on sys.path (the helpers it borrows from tests/ are loaded by file path, and import
``vehicle`` like the rest of it).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from types import ModuleType

import vehicle
from vehicle import Quadrotor
from vehicle.autopilot import Autopilot, run

TESTS = Path(__file__).resolve().parents[1] / "tests"


def load(name: str) -> ModuleType:
    """A helper module from this checkout's tests/, by path (sys.path untouched)."""
    spec = importlib.util.spec_from_file_location(name, TESTS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


class Vehicle:
    """An autopilot on a free loopback port, flown in real time by a runner thread."""

    def __enter__(self) -> Vehicle:
        self.ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0")
        self.port = int(self.ap.urls[0].rsplit(":", 1)[1])
        self.stop = threading.Event()
        self.runner = threading.Thread(target=run, args=(self.ap,),
                                       kwargs={"speedup": 1.0, "stop": self.stop}, daemon=True)
        self.runner.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.runner.join(5.0)
        self.ap.close()


def qgc_once(gcs_qgc: ModuleType) -> dict:
    with Vehicle() as v:
        r = gcs_qgc.run_qgc(v.port, duration=60.0,
                            linger_after_connect=gcs_qgc.STREAM_WATCHDOG_S + 2.0)
    print(r.summary())
    print()
    return {"complete": r.complete, "connect_time_s": r.connect_time_s,
            "retries": [str(e) for e in r.retries], "timeouts": [str(e) for e in r.timeouts],
            "errors": [str(e) for e in r.errors], "param_source": r.param_source,
            "params": len(r.parameters), "param_count": r.param_count_reported,
            "plans": r.plans, "telemetry": r.telemetry,
            "steps": [(s.name, s.duration, s.outcome) for s in r.steps]}


def mavproxy_once(mavproxy: ModuleType) -> dict:
    out: dict = {}
    with Vehicle() as v, tempfile.TemporaryDirectory(prefix="mavproxy-") as home:
        out["vehicle_param_count"] = mavproxy.vehicle_param_count(v.port)
        mp = mavproxy.MavProxy(v.port, Path(home))
        try:
            detected = mp.wait_for(r"Detected vehicle", 15.0)
            got = mp.wait_for(r"Received (\d+) parameters( \(ftp\))?", 60.0)
            out["detected_s"] = None if detected is None else detected[1]
            if got is not None:
                out["params_s"] = got[1]
                out["params_after_detect_s"] = (None if detected is None
                                                else got[1] - detected[1])
                out["params"] = int(got[2].group(1))
                out["via"] = "ftp" if got[2].group(2) else "PARAM_REQUEST_LIST"
            after = mp.send("wp list")
            wp = mp.wait_for(r"Requesting (\d+) waypoints", 10.0, after)
            out["wp_list"] = None if wp is None else int(wp[2].group(1))
            time.sleep(2.0)
        finally:
            mp.close()
        out["output"] = mp.output()
    print("MAVProxy output:")
    print(out["output"])
    print()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1, help="QGC connects to time")
    parser.add_argument("--json", type=Path, help="write the numbers here")
    parser.add_argument("--skip-mavproxy", action="store_true")
    args = parser.parse_args()
    print(f"autopilot under test: {Path(vehicle.__file__).resolve().parent}")
    print()
    gcs_qgc = load("gcs_qgc")
    qgc = []
    for i in range(args.runs):
        print(f"--- scripted QGroundControl, run {i + 1}/{args.runs} ---")
        qgc.append(qgc_once(gcs_qgc))
    mp = None
    if not args.skip_mavproxy:
        print("--- MAVProxy ---")
        mp = mavproxy_once(load("test_gcs_mavproxy"))
    times = [q["connect_time_s"] for q in qgc if q["connect_time_s"] is not None]
    print("=== summary ===")
    print(f"QGC connect time: {statistics.median(times):.3f} s (median of {len(times)})"
          if times else "QGC connect time: never completed")
    for i, q in enumerate(qgc):
        print(f"  run {i + 1}: complete={q['complete']} connect={q['connect_time_s']} "
              f"retries={len(q['retries'])} time-outs={len(q['timeouts'])} "
              f"errors={len(q['errors'])} params={q['params']}/{q['param_count']} via "
              f"{q['param_source']} plans={q['plans']}")
        print("  telemetry first seen (s): " + ", ".join(
            f"{k}={'-' if t is None else f'{t:.2f}'}" for k, t in q["telemetry"].items()))
    if mp is not None:
        print(f"MAVProxy: detected vehicle at {mp.get('detected_s')} s, parameters "
              f"({mp.get('params')}/{mp.get('vehicle_param_count')} via {mp.get('via')}) at "
              f"{mp.get('params_s')} s = {mp.get('params_after_detect_s')} s after detection; "
              f"wp list: {mp.get('wp_list')} waypoints")
    if args.json:
        args.json.write_text(json.dumps({"vehicle": str(Path(vehicle.__file__).parent),
                                         "qgc": qgc, "mavproxy": mp}, indent=2, default=str))


if __name__ == "__main__":
    main()
