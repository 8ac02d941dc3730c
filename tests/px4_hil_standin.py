"""A stand-in for PX4's side of its HIL simulator interface (test fixture only).

Written from the protocol as PX4's ``simulator_mavlink`` documents and uses it, not from its
code: PX4 is the TCP client of the simulator's port; once connected it sends a HEARTBEAT
(autopilot 12, PX4) and asks for HIL_STATE_QUATERNION (SET_MESSAGE_INTERVAL); its clock is
the ``time_usec`` of each HIL_SENSOR with id 0; every HIL_SENSOR is answered with one
HIL_ACTUATOR_CONTROLS stamped with that time (``mode`` 1 = custom, +128 armed; ``flags`` 1 =
lockstep), controls[0..15], motors in [0, 1]. The stand-in keeps every message it gets, so a
test can read HIL_GPS and HIL_STATE_QUATERNION too.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

MODE_CUSTOM, MODE_ARMED, FLAG_LOCKSTEP = 1, 128, 1


class PX4HilStandIn:
    """Connects to the simulator at 127.0.0.1:port as PX4 does and plays its side."""

    def __init__(self, port: int, timeout: float = 10.0, connect_for: float = 20.0) -> None:
        deadline = time.monotonic() + connect_for
        while True:
            try:
                self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.timeout = timeout
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.queue: list[Any] = []
        self.received: list[Any] = []  # every message, in order
        self.send(self.mav.heartbeat_encode(0, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0))
        self.send(self.mav.command_long_encode(0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                               mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
                                               5000, 0, 0, 0, 0, 0))

    def send(self, msg: Any) -> None:
        self.sock.sendall(msg.pack(self.mav))

    def _read(self) -> None:
        data = self.sock.recv(65536)
        if not data:
            raise ConnectionError("the simulator closed the connection")
        for msg in self.mav.parse_buffer(data) or []:
            if msg.get_type() != "BAD_DATA":
                self.received.append(msg)
                self.queue.append(msg)

    def next(self, kind: str = "HIL_SENSOR", timeout: float | None = None) -> Any:
        """The next message of ``kind`` from the simulator (others are kept in ``received``);
        TimeoutError if none comes within ``timeout`` s (the socket's timeout by default)."""
        self.sock.settimeout(self.timeout if timeout is None else timeout)
        while True:
            while self.queue:
                msg = self.queue.pop(0)
                if msg.get_type() == kind:
                    return msg
            self._read()

    def latest(self) -> Any:
        """The newest HIL_SENSOR: at least one is waited for, then whatever else has already
        arrived is read too, as PX4's receiving thread sets its clock from each at once."""
        sensor = self.next("HIL_SENSOR")
        self.sock.setblocking(False)
        try:
            while True:
                try:
                    self._read()
                except BlockingIOError:
                    break
        finally:
            self.sock.setblocking(True)
            self.sock.settimeout(self.timeout)
        for msg in self.queue:
            if msg.get_type() == "HIL_SENSOR":
                sensor = msg
        self.queue.clear()
        return sensor

    def answer(self, sensor: Any, motors: Sequence[float], armed: bool = True) -> None:
        """One HIL_ACTUATOR_CONTROLS for ``sensor``: its time, ``motors`` on controls[0..]."""
        controls = [float(m) for m in motors] + [0.0] * (16 - len(motors))
        self.send(self.mav.hil_actuator_controls_encode(
            sensor.time_usec, controls, MODE_CUSTOM | (MODE_ARMED if armed else 0),
            FLAG_LOCKSTEP))

    def step(self, motors: Sequence[float], armed: bool = True) -> Any:
        """Lockstep: answer the newest HIL_SENSOR (waiting for one); returns it."""
        sensor = self.latest()
        self.answer(sensor, motors, armed)
        return sensor

    def fly(self, motors: Sequence[float], steps: int) -> list[Any]:
        return [self.step(motors) for _ in range(steps)]

    def since(self, start: int, kind: str) -> list[Any]:
        """The ``kind`` messages received from index ``start`` of ``received`` on."""
        return [m for m in self.received[start:] if m.get_type() == kind]

    def close(self) -> None:
        self.sock.close()
