"""What a frame source puts on Zenoh: one vehicle's numbered flow frames and state.

Shared by every source of frames (our autopilot's airframe, ArduPilot driving the airframe, a
real vehicle's telemetry in a virtual tunnel, and the camera node: a real camera's estimated
flow, ``flow_node``), so ``fly`` and the recorder see the same stream whichever produced it.
Frames go reliable with congestion control BLOCK: a slow recorder slows the sim (or the camera
node) rather than losing frames (docs/frames.md).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from bee_sitl.frames import SOURCE_CODES, FlowFrame, encode_json, key, open_session, zenoh_config


class FramePublisher:
    """Publishes ``bee/<vehicle>/flow`` and ``bee/<vehicle>/state``, numbering the frames."""

    def __init__(self, vehicle: str, listen: Sequence[str],
                 config_file: str | None = None, source: str = "geometric",
                 connect: Sequence[str] = (), mode: str | None = None) -> None:
        """``config_file``: ``--zenoh-config``, Zenoh's own file (TLS, users, access control).
        ``source``: what made the flow (``frames.SOURCE_CODES``), said in every frame.
        ``connect``, ``mode``: ``--zenoh-connect`` and ``--zenoh-mode``, to publish through a
        router (``bee-sitl router``) as its client instead of listening as a peer."""
        import zenoh

        self.source = SOURCE_CODES[source]  # an unknown source fails before a session opens
        self.session = open_session(zenoh_config(listen=list(listen), connect=list(connect),
                                                 config_file=config_file, mode=mode))
        reliable = {"congestion_control": zenoh.CongestionControl.BLOCK,
                    "reliability": zenoh.Reliability.RELIABLE}
        try:
            self._flow = self.session.declare_publisher(key(vehicle, "flow"), **reliable)
            self._state = self.session.declare_publisher(key(vehicle, "state"), **reliable)
        except BaseException:
            self.session.close()  # its publishers with it: no session left open behind a refusal
            raise
        self.seq = -1
        self.frame: tuple[bytes, bytes] | None = None  # the last frame, as sent
        self.published_at = 0.0  # wall time of the last frame (latency measurements)

    def publish(self, t: float, position: np.ndarray, velocity: np.ndarray, euler: np.ndarray,
                obs: np.ndarray, state: dict[str, Any]) -> None:
        """The next frame and the state beside it (``state`` adds its fields to the pose)."""
        self.seq += 1
        self.frame = FlowFrame(self.seq, t, position, velocity, euler, obs,
                               self.source).encode()
        self._flow.put(self.frame[0], attachment=self.frame[1])
        self.published_at = time.monotonic()
        self._state.put(encode_json({
            "seq": self.seq, "t": t, "position": np.asarray(position).tolist(),
            "velocity": np.asarray(velocity).tolist(), "euler": np.asarray(euler).tolist(),
            **state}))

    def skip(self) -> None:
        """Use up the next sequence number for a frame that will never be sent (a camera node
        withholding one), so every reader counts the gap instead of never knowing."""
        self.seq += 1

    def matched(self) -> bool:
        """Whether anyone subscribes to the flow frames now: a replay waits for its reader."""
        return bool(self._flow.matching_status.matching)

    def resend(self) -> None:
        """The last frame again, same sequence number (readers drop repeats)."""
        if self.frame is not None:
            self._flow.put(self.frame[0], attachment=self.frame[1])

    def close(self) -> None:
        for pub in (self._flow, self._state):
            pub.undeclare()
        self.session.close()
