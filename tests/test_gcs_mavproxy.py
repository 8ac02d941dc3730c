"""MAVProxy 1.8.75, ArduPilot's own command-line ground station, against the autopilot.

MAVProxy runs as a real subprocess with its default modules (log, signing, wp, rally, fence,
ftp, param, ...), connected over TCP to an autopilot flown in real time by a runner thread, its
HOME and working directory in a temporary directory so its logs (mav.tlog, mav.parm, way.txt)
land there. Every line it prints is kept with a timestamp, so a failure shows the whole
connect.

How MAVProxy 1.8.75 is driven: ``--non-interactive`` and ``--daemon`` never read standard
input (the main thread only sleeps), and ``--cmd`` commands run at start-up, before the link
has seen the vehicle's HEARTBEAT. So MAVProxy runs in its normal interactive mode with its
standard input on a pipe, and the test types ``wp list`` etc. once the parameters are in,
as a user at the console would.

What is checked is what MAVProxy tells its user: the vehicle detected, every parameter
received over MAVLink FTP (``Received N parameters (ftp)``, N = the vehicle's count),
``wp list``/``fence list``/``rally list`` answered (``Requesting N waypoints ...``, and for a
non-empty list ``Saved waypoints to way.txt``), and none of ``fence breach``, a pre-arm or
arming complaint, or an FTP/protocol time-out.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from vehicle.autopilot import Autopilot

pytestmark = pytest.mark.timeout(150)

CONNECT_S = 15.0      # HEARTBEAT to "Detected vehicle": MAVProxy waits for it at start-up
PARAMS_S = 30.0       # generous: a timed-out FTP attempt shows up below as "timed out"
ANSWER_S = 10.0       # a list command to its MISSION_COUNT
SETTLE_S = 3.0        # after the last answer, for late warnings (SYS_STATUS comes at 1 Hz)
BAD_LINES = (          # what MAVProxy prints when the vehicle is not healthy or not answering
    re.compile(r"fence breach", re.I),                  # fence module: GEOFENCE unhealthy
    re.compile(r"pre-?arm", re.I),                      # ArduPilot's "PreArm: ..." texts
    re.compile(r"\barm(ing)?\b.*(fail|denied|refus|not)", re.I),
    re.compile(r"time[d]?[ _-]?out", re.I),             # "FTP: request timed out", ...
    re.compile(r"Failed to load module", re.I),
    re.compile(r"Traceback|Error:", re.I),
)


def mavproxy_command() -> list[str]:
    """The venv's mavproxy.py, as ``make setup`` installs it, else ``python -m``."""
    script = Path(sys.executable).with_name("mavproxy.py")
    if script.exists():
        return [sys.executable, str(script)]
    return [sys.executable, "-m", "MAVProxy.mavproxy"]


class MavProxy:
    """A MAVProxy subprocess with its output collected line by line, with timestamps."""

    def __init__(self, port: int, home: Path) -> None:
        env = {**os.environ, "HOME": str(home), "PYTHONUNBUFFERED": "1"}
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen(
            [*mavproxy_command(), f"--master=tcp:127.0.0.1:{port}"],
            cwd=home, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, bufsize=1, start_new_session=True)
        self.lines: list[tuple[float, str]] = []
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append((time.monotonic() - self.t0, line.rstrip("\n")))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def wait_for(self, pattern: str, timeout: float, after: int = 0
                 ) -> tuple[int, float, re.Match] | None:
        """The first line from index ``after`` on matching ``pattern``: (index, t, match)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for i in range(after, len(self.lines)):
                    m = rx.search(self.lines[i][1])
                    if m:
                        return i, self.lines[i][0], m
                after = len(self.lines)
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self.proc.poll() is not None:
                    return None
                self._cond.wait(min(remaining, 0.2))

    def send(self, command: str) -> int:
        """Type a command; returns the output index from which its answer can come."""
        with self._cond:
            index = len(self.lines)
        assert self.proc.stdin is not None
        with contextlib.suppress(OSError):  # MAVProxy already gone: its output says why
            self.proc.stdin.write(command + "\n")
            self.proc.stdin.flush()
        return index

    def output(self) -> str:
        with self._cond:
            return "\n".join(f"{t:7.3f}s  {line}" for t, line in self.lines)

    def close(self) -> None:
        """Close stdin (MAVProxy exits on EOF), then end the whole process group."""
        try:
            if self.proc.stdin:
                self.proc.stdin.close()
            self.proc.wait(3.0)
        except (OSError, subprocess.TimeoutExpired):
            pass
        for sig in (signal.SIGTERM, signal.SIGKILL):
            if self.proc.poll() is not None:
                break
            try:
                os.killpg(self.proc.pid, sig)
                self.proc.wait(3.0)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                pass
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)  # anything it left in its group
        self._reader.join(2.0)


def vehicle_param_count(port: int) -> int | None:
    """The vehicle's own parameter count (PARAM_VALUE.param_count), asked over its own link:
    the number every ground station must end up with."""
    link = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=254)
    try:
        if link.wait_heartbeat(timeout=5.0) is None:
            return None
        link.mav.param_request_read_send(1, 1, b"", 0)
        m = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=5.0)
        return None if m is None else m.param_count
    finally:
        link.close()


def _list_answered(mp: MavProxy, command: str, items: str, problems: list[str]) -> None:
    """Type ``<command>`` and check MAVProxy's answer: "Requesting N <items> t=...", and for
    N > 0 the items saved ("Saved <items> to ...") once all have arrived."""
    after = mp.send(command)
    got = mp.wait_for(rf"Requesting (\d+) {items}", ANSWER_S, after)
    if got is None:
        problems.append(f"'{command}': no 'Requesting N {items}' within {ANSWER_S} s "
                        "(no MISSION_COUNT)")
        return
    if int(got[2].group(1)) > 0 and mp.wait_for(rf"Saved {items} to", ANSWER_S, got[0]) is None:
        problems.append(f"'{command}': {got[2].group(1)} {items} announced, never all received")


@pytest.mark.slow
def test_mavproxy_connects_fetches_parameters_and_lists_plans(realtime_ap: Autopilot) -> None:
    vehicle = realtime_ap
    port = int(vehicle.urls[0].rsplit(":", 1)[1])
    expected = vehicle_param_count(port)
    assert expected, "the vehicle does not answer PARAM_REQUEST_READ"
    problems: list[str] = []
    with tempfile.TemporaryDirectory(prefix="mavproxy-") as home:
        mp = MavProxy(port, Path(home))
        try:
            if mp.wait_for(r"Detected vehicle 1:1", CONNECT_S) is None:
                problems.append(f"no 'Detected vehicle 1:1' within {CONNECT_S} s")
            else:
                got = mp.wait_for(r"Received (\d+) parameters \(ftp\)", PARAMS_S)
                if got is None:  # FTP first: the fallback to PARAM_REQUEST_LIST waits a time-out
                    problems.append(f"no 'Received N parameters (ftp)' within {PARAMS_S} s")
                elif int(got[2].group(1)) != expected:
                    problems.append(f"MAVProxy received {got[2].group(1)} parameters, the "
                                    f"vehicle has {expected}")
                after = mp.send("param status")
                if mp.wait_for(rf"Have {expected}/{expected} params", ANSWER_S, after) is None:
                    problems.append(f"'param status' did not say 'Have {expected}/{expected}'")
                _list_answered(mp, "wp list", "waypoints", problems)
                _list_answered(mp, "fence list", "fence items", problems)
                _list_answered(mp, "rally list", "rally items", problems)
                time.sleep(SETTLE_S)
        finally:
            mp.close()
        text = mp.output()
    if "No module named" in text:
        missing = re.findall(r"No module named '([^']+)'", text)
        problems.insert(0, f"MAVProxy cannot start: missing Python module(s) {missing} "
                           "(the Makefile installs MAVProxy with --no-deps)")
    for rx in BAD_LINES:
        problems += [f"MAVProxy printed: {line!r}" for line in text.splitlines()
                     if rx.search(line)]
    if problems:
        pytest.fail("\n  ".join([f"{len(problems)} problem(s):", *problems])
                    + "\n\nMAVProxy's output:\n" + text, pytrace=False)
