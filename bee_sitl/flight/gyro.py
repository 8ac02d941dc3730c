"""The camera node's MAVLink side: the vehicle's body rates (to derotate the flow) and pose.

Why: image flow holds the vehicle's rotation as well as its translation, and the policy was
trained on translational flow alone (W = 0); the gyro's rates over the period between two
frames let the estimator subtract the rotation. ArduPilot's ATTITUDE carries them (rollspeed,
pitchspeed, yawspeed: FRD body rates, rad/s); without it the IMU's gyro (SCALED_IMU*,
RAW_IMU, mrad/s as ArduPilot sends them) stands in. LOCAL_POSITION_NED and ATTITUDE's angles
fill the frame's pose. A thread reads the link; each sample is kept with its arrival time, so a
frame pair averages the rates that arrived between its two frames. A TCP link the autopilot
closes (or resets) sets ``closed`` and ends the thread: no rate will come again, and the node
exits instead of withholding every frame from then on.
"""

from __future__ import annotations

import collections
import threading
import time
from typing import Any

import numpy as np

from bee_sitl.flight.client import OwnHeartbeat
from bee_sitl.flight.intervals import set_message_interval

STREAM_US = 20_000  # ATTITUDE asked for at 50 Hz
POSITION_US = 50_000  # LOCAL_POSITION_NED at 20 Hz: the pose is only reported
STALE_S = 0.25  # s: rates older than this at a frame are no rates (12 samples missed)
ASK_EVERY_S = 2.0  # ask for the streams again while no ATTITUDE comes
SOURCE_SYSTEM = 255  # a ground station's id: accepted even with SYSID_ENFORCE
SOURCE_COMPONENT = 193  # MAV_COMP_ID_ONBOARD_COMPUTER3 (fly is 191, pose-from 192)
IMU = ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU")  # the fallback, best first


class VehicleLink:
    """Body rates and pose from an autopilot, read by a thread; ``close()`` ends it."""

    def __init__(self, url: str) -> None:
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.url = url
        try:
            self.conn = mavutil.mavlink_connection(url, source_system=SOURCE_SYSTEM,
                                                   source_component=SOURCE_COMPONENT,
                                                   autoreconnect=False)
        except OSError as exc:
            raise OSError(f"--mavlink {url}: cannot open it ({exc})") from None
        self.closed: str | None = None  # why the autopilot's side went away, once it has
        if hasattr(self.conn, "handle_eof"):  # TCP: pymavlink prints a line per read after EOF
            self.conn.handle_eof = lambda: self._lost("the autopilot closed the link")
            self.conn.handle_disconnect = lambda: self._lost("the link was reset")
        self._lock = threading.Lock()
        self._samples: collections.deque[tuple[float, str, np.ndarray]] = \
            collections.deque(maxlen=1000)
        self.position = np.zeros(3)
        self.velocity = np.zeros(3)
        self.euler = np.zeros(3)
        self.kind: str | None = None  # what the rates came from last
        self.received = 0
        self._attitude_at = -float("inf")  # when the last ATTITUDE arrived
        self._target: tuple[int, int] | None = None
        self._asked = -float("inf")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        heartbeat = OwnHeartbeat(self.conn)
        while not self._stop.is_set():
            if self._target is not None:
                heartbeat()
                quiet = time.monotonic() - max(self._attitude_at, self._asked)
                if quiet > ASK_EVERY_S:  # no ATTITUDE stream (yet, or any more): ask
                    self._request_streams()
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except (OSError, ConnectionError):
                if self.closed is not None:
                    return  # no more rates: the node sees ``closed``, says so and exits
                time.sleep(0.1)
                continue
            if msg is not None:
                self._on(msg)

    def _lost(self, why: str) -> None:
        if self.closed is None:
            self.closed = why  # the node says it, once, and exits
        raise ConnectionError(why)

    def _request_streams(self) -> None:
        """ATTITUDE at 50 Hz, LOCAL_POSITION_NED at 20 Hz (MAV_CMD_SET_MESSAGE_INTERVAL)."""
        m = self.mavutil.mavlink
        self._asked = time.monotonic()
        assert self._target is not None
        for msg_id, us in ((m.MAVLINK_MSG_ID_ATTITUDE, STREAM_US),
                           (m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, POSITION_US)):
            try:
                set_message_interval(self.conn.mav, *self._target, msg_id, us)
            except (OSError, ConnectionError):
                return

    def _on(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        now = time.monotonic()
        gcs = kind == "HEARTBEAT" and msg.autopilot == self.mavutil.mavlink.MAV_AUTOPILOT_INVALID
        if self._target is None and kind in ("HEARTBEAT", "ATTITUDE", *IMU) and not gcs:
            self._target = (msg.get_srcSystem(), msg.get_srcComponent())
        rates = None
        if kind == "ATTITUDE":
            rates = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=np.float64)
            self._attitude_at = now
            with self._lock:
                self.euler = np.array([msg.roll, msg.pitch, msg.yaw], dtype=np.float64)
        elif kind in IMU:
            rates = 1e-3 * np.array([msg.xgyro, msg.ygyro, msg.zgyro], dtype=np.float64)
        elif kind == "LOCAL_POSITION_NED":
            with self._lock:
                self.position = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
                self.velocity = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
        if rates is not None and np.isfinite(rates).all():
            with self._lock:
                self._samples.append((now, kind, rates))
                self.received += 1

    def wait(self, timeout: float, stop: threading.Event | None = None) -> bool:
        """True once body rates have arrived; False after ``timeout`` s, ``stop``, or once the
        link has closed (``closed`` says why)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not (stop is not None and stop.is_set()) \
                and self.closed is None:
            if self.received:
                return True
            time.sleep(0.02)
        return bool(self.received)

    def rates(self, start: float, end: float) -> np.ndarray | None:
        """Mean FRD body rates (rad/s) of the samples that arrived in [start, end]
        (``time.monotonic()``), the best kind only (ATTITUDE, else an IMU's); else the
        latest sample before ``end`` if fresh; None when the gyro has gone quiet."""
        with self._lock:
            window = [s for s in self._samples if start <= s[0] <= end]
            if not window:
                before = [s for s in self._samples if s[0] <= end]
                window = before[-1:] if before and end - before[-1][0] < STALE_S else []
        if not window:
            return None
        rank = {k: i for i, k in enumerate(("ATTITUDE", *IMU))}
        best = min(rank[s[1]] for s in window)
        chosen = [s[2] for s in window if rank[s[1]] == best]
        self.kind = next(s[1] for s in window if rank[s[1]] == best)
        return np.mean(chosen, axis=0)

    def pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The latest LOCAL_POSITION_NED position, velocity and ATTITUDE angles (zeros until
        they arrive)."""
        with self._lock:
            return self.position.copy(), self.velocity.copy(), self.euler.copy()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()
