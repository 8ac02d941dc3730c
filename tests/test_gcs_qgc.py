"""QGroundControl's first minute against the autopilot, with QGC's own time-outs and retries.

The scripted client (tests/gcs_qgc.py) replays QGC's connect sequence over a real loopback
link: AUTOPILOT_VERSION, component metadata, the parameters (MAVLink FTP ``@PARAM/param.pck``
first, PARAM_REQUEST_LIST as fall-back), then mission, fence and rally, while the APM plugin's
stream requests and its 10 s BATTERY_STATUS/HOME_POSITION watchdog run alongside. QGC never
fails a connect: a vehicle that does not answer costs it a time-out and a retry, and a missing
stream leaves a blank on the fly view. So these tests assert what a user of QGC would notice:
no retry and no time-out anywhere, every item the fly view shows, every parameter, the three
plans, and a connect that took no longer than its round trips.

The autopilot runs at speedup 1 because QGC's timers are wall-clock timers (see the module
docstring of gcs_qgc); the vehicle sits on the ground in STABILIZE, as a vehicle does when a
ground station connects to it.
"""

from __future__ import annotations

import pytest
from gcs_qgc import (
    COMMAND_ACK_TIMEOUT_S,
    FTP_ACK_TIMEOUT_S,
    PLAN_ACK_TIMEOUT_S,
    STREAM_WATCHDOG_S,
    QgcResult,
    run_qgc,
)

from vehicle.autopilot import Autopilot

pytestmark = pytest.mark.timeout(150)

# Without a retry, QGC's connect is a chain of request/answer round trips on loopback (about
# 20: AUTOPILOT_VERSION, two metadata requests, the FTP open/bursts/reset or the parameter
# stream, three plan transactions), each answered within one poll of the autopilot's runner.
# Any one QGC time-out costs at least 1 s (FTP ACK 1 s, plan ACK 1.5 s, command ACK 3 s), so a
# connect slower than the shortest command time-out has waited on something: that is the bound.
CONNECT_BOUND_S = COMMAND_ACK_TIMEOUT_S
assert CONNECT_BOUND_S > FTP_ACK_TIMEOUT_S and CONNECT_BOUND_S > PLAN_ACK_TIMEOUT_S

# What QGC's fly view shows, and from which message (gcs_qgc.QgcClient._facts):
# GPS lock from GPS_RAW_INT.fix_type >= 3D (VehicleGPSFactGroup), ground speed and climb from
# VFR_HUD (VehicleFactGroup::_handleVfrHud), the battery from BATTERY_STATUS
# (BatteryFactGroupListModel: no BATTERY_STATUS, no battery indicator), home from
# HOME_POSITION (Vehicle::_handleHomePosition), "Ready To Fly" from SYS_STATUS's
# MAV_SYS_STATUS_PREARM_CHECK enabled and healthy (Vehicle::_handleSysStatus).
SHOWN = ("gps_fix", "ground_speed", "climb", "battery", "home", "prearm_ready")


@pytest.fixture
def vehicle_port(realtime_ap: Autopilot) -> int:
    """The real-time autopilot's TCP port."""
    return int(realtime_ap.urls[0].rsplit(":", 1)[1])


def first_minute_problems(r: QgcResult) -> list[str]:
    """Everything QGC expects of a healthy ArduPilot vehicle that this run did not get."""
    problems = []
    if not r.heartbeat:
        return ["QGC saw no HEARTBEAT from component 1"]
    if not r.complete:
        problems.append("QGC's connect sequence did not finish")
    problems += [f"QGC time-out: {e}" for e in r.timeouts]
    problems += [f"QGC retry: {e}" for e in r.retries]
    problems += [f"QGC error: {e}" for e in r.errors]
    steps = {s.name: s.outcome for s in r.steps}
    # QGC loads fence and rally only when AUTOPILOT_VERSION advertises them
    # (GeoFenceManager::supported / RallyPointManager::supported); ArduPilot does.
    for name in ("AUTOPILOT_VERSION", "parameters", "mission", "fence", "rally"):
        if not steps.get(name, "").startswith("ok"):
            problems.append(f"connect step {name}: {steps.get(name, 'never reached')}")
    if not r.parameters_complete:
        problems.append(f"parameters incomplete: {len(r.parameters)} loaded, vehicle reports "
                        f"{r.param_count_reported}, missing indices {r.missing_params[:10]}")
    if r.param_count_probe != len(r.parameters):
        problems.append(f"PARAM_VALUE.param_count is {r.param_count_probe}, QGC loaded "
                        f"{len(r.parameters)}")
    for name in ("fence", "rally"):
        if r.plans.get(name) not in (0, None):  # None is reported by the step above
            problems.append(f"{name} not empty on a fresh vehicle: {r.plans[name]} items")
    missing = [item for item in SHOWN if r.telemetry.get(item) is None]
    if missing:
        problems.append(f"QGC's fly view would show nothing for {missing}")
    prearm = [t for _, t in r.texts if t.lower().startswith("prearm")]
    if prearm:
        problems.append(f"QGC would show pre-arm errors {prearm}")
    if r.connect_time_s is None or r.connect_time_s >= CONNECT_BOUND_S:
        problems.append(f"connect took {r.connect_time_s} s, bound {CONNECT_BOUND_S} s")
    return problems


def check_first_minute(r: QgcResult) -> None:
    """Fail with every problem at once and QGC's transcript."""
    problems = first_minute_problems(r)
    if problems:
        pytest.fail(f"{len(problems)} problem(s) a QGC user would see:\n  "
                    + "\n  ".join(problems) + "\n\n" + r.summary(), pytrace=False)


@pytest.mark.slow
def test_qgc_connect_and_one_stream_watchdog_period(vehicle_port: int) -> None:
    """The connect sequence, then one period of the APM plugin's 10 s stream watchdog: long
    enough to see every streamed item and any re-request of the stream rates."""
    r = run_qgc(vehicle_port, duration=30.0, linger_after_connect=STREAM_WATCHDOG_S + 2.0)
    check_first_minute(r)


@pytest.mark.slow
def test_qgc_first_minute(vehicle_port: int) -> None:
    """A full minute connected: no time-out, retry or watchdog re-request at any point."""
    r = run_qgc(vehicle_port, duration=60.0)
    check_first_minute(r)
    if r.duration_s < 59.0:
        pytest.fail(f"ran {r.duration_s:.1f} s, not a minute\n" + r.summary(), pytrace=False)
