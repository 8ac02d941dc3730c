"""When each message goes out: ArduPilot's stream groups, SRn_ rates and message intervals.

ArduPilot does not stream on its own: each MAVLink channel starts from its ``SRn_*`` stream
rates (ArduCopter's defaults are 0, so a fresh channel gets nothing but the 1 Hz HEARTBEAT),
and a ground station asks for the rest, with REQUEST_DATA_STREAM per group (QGroundControl,
Mission Planner, MAVProxy) or MAV_CMD_SET_MESSAGE_INTERVAL per message (MAVSDK, QGC for
HOME_POSITION and EXTENDED_SYS_STATE). The groups below are ArduPilot's
(``GCS_MAVLink_Parameters.cpp``'s STREAM_*_msgs tables), reduced to the messages this
autopilot sends.

Channels: channel n is the n-th connection string given to the autopilot (as ArduPilot's
channels follow its MAVLink serial ports). Every peer on channel n starts from the ``SRn_*``
rates; REQUEST_DATA_STREAM and SET_MESSAGE_INTERVAL change that peer only (each TCP client
or UDP address is its own channel instance here); a PARAM_SET of ``SRn_*`` re-rates every
peer on channel n at once (ArduPilot applies it at the next boot).

Scheduling runs on the autopilot's clock, simulation time, and at most once per control
period: an interval shorter than the control period is sent once per period.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.autopilot.endpoints import Peer
from vehicle.autopilot.link import Links

M = mavlink


@dataclass(frozen=True, slots=True)
class Group:
    """One ArduPilot stream group: its REQUEST_DATA_STREAM id and the messages we send in it."""

    stream_id: int | None  # MAV_DATA_STREAM_*, None: not reachable by REQUEST_DATA_STREAM
    messages: tuple[int, ...]


# Keyed by the SRn_ parameter suffix, in ArduPilot's order (GCS_MAVLINK::streams).
GROUPS: dict[str, Group] = {
    "RAW_SENS": Group(M.MAV_DATA_STREAM_RAW_SENSORS, ()),  # RAW_IMU, SCALED_PRESSURE: not sent
    "EXT_STAT": Group(M.MAV_DATA_STREAM_EXTENDED_STATUS,
                      (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_MISSION_CURRENT,
                       M.MAVLINK_MSG_ID_GPS_RAW_INT)),
    "RC_CHAN": Group(M.MAV_DATA_STREAM_RC_CHANNELS, ()),  # no RC, no servo outputs here
    "RAW_CTRL": Group(M.MAV_DATA_STREAM_RAW_CONTROLLER, ()),  # empty in ArduPilot too
    "POSITION": Group(M.MAV_DATA_STREAM_POSITION,
                      (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)),
    "EXTRA1": Group(M.MAV_DATA_STREAM_EXTRA1, (M.MAVLINK_MSG_ID_ATTITUDE,)),
    "EXTRA2": Group(M.MAV_DATA_STREAM_EXTRA2, (M.MAVLINK_MSG_ID_VFR_HUD,)),
    "EXTRA3": Group(M.MAV_DATA_STREAM_EXTRA3,
                    (M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_BATTERY_STATUS)),
    "PARAMS": Group(None, ()),  # PARAM_VALUE: a list request is answered at once here
    "ADSB": Group(None, ()),
}
_BY_STREAM = {g.stream_id: name for name, g in GROUPS.items() if g.stream_id is not None}
GROUP_OF = {msg: name for name, g in GROUPS.items() for msg in g.messages}

# In no group, as in ArduCopter: HEARTBEAT is always 1 Hz; the others only on request
# (REQUEST_MESSAGE) or SET_MESSAGE_INTERVAL. HOME_POSITION also goes out on arming.
UNGROUPED = (M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
             M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
             M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
KNOWN_MESSAGES = frozenset(GROUP_OF) | frozenset(UNGROUPED)
HEARTBEAT_S = 1.0

_RATE_PARAM = re.compile(r"SR(\d+)_([A-Z0-9_]+)$")


def rate_param(channel: int, group: str) -> str:
    """The parameter that holds ``group``'s default rate on ``channel``, e.g. SR0_EXTRA1."""
    return f"SR{channel}_{group}"


def group_interval(hz: float) -> float:
    """A group rate in Hz as ArduPilot turns it into an interval: 1000 // Hz ms, 0 = off
    (and, as there, a rate above 1000 Hz rounds to 0 ms and stops the group)."""
    hz = int(hz)
    return 0.0 if hz <= 0 else min(1000 // hz, 60000) / 1000.0


class Schedule:
    """One peer's group rates, message intervals and due times, on the autopilot's clock."""

    def __init__(self, now: float, channel: int = 0,
                 rates: Mapping[str, float] | None = None) -> None:
        self.channel = channel
        self.rates = dict.fromkeys(GROUPS, 0)
        self.interval: dict[int, float] = {M.MAVLINK_MSG_ID_HEARTBEAT: HEARTBEAT_S}
        self.due: dict[int, float] = {M.MAVLINK_MSG_ID_HEARTBEAT: now}  # at the first chance
        for group, hz in (rates or {}).items():
            self.set_rate(group, hz, now)

    def set_rate(self, group: str, hz: float, now: float) -> None:
        """One group at ``hz`` (0 stops it): every message in it, as ArduPilot's
        initialise_message_intervals_for_stream (a SET_MESSAGE_INTERVAL is overridden)."""
        self.rates[group] = int(hz)
        for msg_id in GROUPS[group].messages:
            self._set(msg_id, group_interval(hz), now)

    def _set(self, msg_id: int, seconds: float, now: float) -> None:
        self.interval[msg_id] = seconds
        self.due[msg_id] = now

    def default_interval(self, msg_id: int) -> float:
        """What interval 0 ("default") restores: HEARTBEAT 1 s, a group's message its group's
        current rate, anything else not streamed (ArduPilot's get_default_interval)."""
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return HEARTBEAT_S
        group = GROUP_OF.get(msg_id)
        return 0.0 if group is None else group_interval(self.rates[group])

    def pop_due(self, now: float) -> list[int]:
        """Message ids due at ``now``; each is rescheduled one interval later (no bursts after
        a long step: a message that fell behind is sent once and re-phased)."""
        out = []
        for msg_id, interval in self.interval.items():
            due = self.due.get(msg_id)
            if interval > 0.0 and due is not None and now >= due - 1e-9:
                out.append(msg_id)
                nxt = due + interval
                self.due[msg_id] = nxt if nxt > now + 1e-9 else now + interval
        return out

    def set_interval(self, msg_id: int, interval_us: float, now: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL with ArduPilot's rules; returns the MAV_RESULT.

        0 restores the default, -1 stops the message, other negatives are DENIED, intervals
        are truncated to whole ms within 1 ms..60 s.
        """
        if msg_id not in KNOWN_MESSAGES or not math.isfinite(interval_us):
            return M.MAV_RESULT_DENIED
        if interval_us == 0:
            seconds = self.default_interval(msg_id)
        elif interval_us == -1:
            seconds = 0.0
        elif interval_us < 0:
            return M.MAV_RESULT_DENIED
        elif interval_us < 1000:
            seconds = 0.001
        else:
            seconds = min(int(interval_us) // 1000, 60000) / 1000.0
        self._set(msg_id, seconds, now)
        return M.MAV_RESULT_ACCEPTED

    def interval_us(self, msg_id: int) -> int:
        """Current interval for MESSAGE_INTERVAL: microseconds, -1 when not streamed."""
        seconds = self.interval.get(msg_id, 0.0)
        return round(seconds * 1e6) if seconds > 0.0 else -1

    def request_data_stream(self, msg: mavlink.MAVLink_message, now: float) -> None:
        """REQUEST_DATA_STREAM as ArduPilot's handle_request_data_stream: start_stop 1 sets
        the group (MAV_DATA_STREAM_ALL: every group but PARAMS) to req_message_rate Hz, 0
        stops it, anything else and unknown streams are ignored."""
        if msg.start_stop == 0:
            hz = 0
        elif msg.start_stop == 1:
            hz = msg.req_message_rate
        else:
            return
        if msg.req_stream_id == M.MAV_DATA_STREAM_ALL:
            for group in GROUPS:
                if group != "PARAMS":
                    self.set_rate(group, hz, now)
        elif msg.req_stream_id in _BY_STREAM:
            self.set_rate(_BY_STREAM[msg.req_stream_id], hz, now)


def schedule_of(peer: Peer) -> Schedule:
    """The peer's schedule (MAV_CMD_SET/GET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM act on
    it)."""
    return peer.data["schedule"]


def greet(peer: Peer, now: float, links: Links | None, values: Mapping[str, float]) -> None:
    """A new peer: the SRn_ rates of its channel (the index of its endpoint in ``links``; 0
    while the links are being opened) from ``now``; ArduCopter's defaults send only the
    HEARTBEAT, at the first chance."""
    endpoints = [] if links is None else links.endpoints
    channel = next((n for n, ep in enumerate(endpoints) if peer in ep.peers), 0)
    rates = {g: values.get(rate_param(channel, g), 0) for g in GROUPS}
    peer.data["schedule"] = Schedule(now, channel, rates)


def request(peer: Peer, msg: mavlink.MAVLink_message, now: float) -> None:
    """REQUEST_DATA_STREAM from ``peer``: changes that peer's rates only."""
    schedule_of(peer).request_data_stream(msg, now)


def retune(peers: Iterable[Peer], name: str, value: float, now: float) -> bool:
    """A written SRn_<group> parameter re-rates every peer on channel n; True if ``name`` is
    one."""
    match = _RATE_PARAM.match(name)
    if match is None or match.group(2) not in GROUPS:
        return False
    channel, group = int(match.group(1)), match.group(2)
    for peer in peers:
        schedule = peer.data.get("schedule")
        if schedule is not None and schedule.channel == channel:
            schedule.set_rate(group, value, now)
    return True
