"""The MAVLink mission protocol for MISSION, FENCE and RALLY, answered as ArduPilot does.

One transfer state per mission type, shared by every link, as ArduPilot's
``MissionItemProtocol`` objects are (the items and their checks: :mod:`vehicle.autopilot.plans`):

* MISSION_REQUEST_LIST -> MISSION_COUNT (the mission counts home, its item 0);
  MISSION_REQUEST_INT -> MISSION_ITEM_INT (a bad seq: MISSION_COUNT, then MISSION_ACK
  INVALID_SEQUENCE). Downloads keep no state, so a GCS's closing MISSION_ACK is consumed
  silently, as ArduPilot does.
* MISSION_COUNT starts an upload: the vehicle asks for each item with MISSION_REQUEST
  (ArduPilot's request message; every GCS answers it with MISSION_ITEM_INT), asks again
  after RESEND_S, and ends with MISSION_ACK ACCEPTED or the reason it refused (NO_SPACE,
  UNSUPPORTED_FRAME, INVALID_PARAMn, ERROR, ...). An item out of order gets INVALID_SEQUENCE
  and the upload waits on; UPLOAD_TIMEOUT_S without an item ends it with
  OPERATION_CANCELLED. While a system uploads a type, other systems are DENIED for it.
* MISSION_CLEAR_ALL -> MISSION_ACK; MISSION_WRITE_PARTIAL_LIST re-uploads a range.

Nothing is flown (there is no AUTO mode). MISSION_SET_CURRENT is ignored.
:func:`current_message` builds the MISSION_CURRENT ArduPilot streams with the mission.
Timeouts run on the wall clock, as the GCS's do, so they also run while lockstep holds
simulated time still.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.autopilot import plans
from vehicle.autopilot import telemetry as telem
from vehicle.autopilot.endpoints import Peer
from vehicle.autopilot.plans import Item, Plan

M = mavlink

MESSAGES = frozenset({"MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST",
                      "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_CLEAR_ALL",
                      "MISSION_WRITE_PARTIAL_LIST", "MISSION_ACK", "MISSION_SET_CURRENT"})

UPLOAD_TIMEOUT_S = 8.0  # ArduPilot's upload_timeout_ms: wall seconds since the last item
RESEND_S = 1.0  # ArduPilot asks again for an item after 1 s (plus stream slowdown, none here)

Source = tuple[int, int]  # the sender's (system, component)


def _i32(v: float) -> int:
    """A float as MISSION_ITEM_INT's int32 x/y: truncated, clamped, 0 for NaN."""
    return max(-(1 << 31), min((1 << 31) - 1, int(v))) if math.isfinite(v) else 0


def _item_of(msg: mavlink.MAVLink_message) -> Item | int:
    """MISSION_ITEM_INT as an Item; a MISSION_ITEM converted (locations in degE7) or refused."""
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM" and msg.command in plans.LOCATION_CMDS:
        if not abs(x) <= 90.0:
            return M.MAV_MISSION_INVALID_PARAM5_X
        if not abs(y) <= 180.0:
            return M.MAV_MISSION_INVALID_PARAM6_Y
        x, y = x * 1e7, y * 1e7
    return Item(msg.command, msg.frame, (msg.param1, msg.param2, msg.param3, msg.param4),
                _i32(x), _i32(y), float(msg.z), msg.autocontinue)


def _tell(peer: Peer, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
    """A STATUSTEXT to one link (ArduPilot's link->send_text)."""
    for m in telem.statustext(severity, text, 0):
        peer.send(m)


def _ack(peer: Peer, to: Source, kind: int, result: int) -> None:
    peer.send(M.MAVLink_mission_ack_message(to[0], to[1], result, kind))


class Missions:
    """The vehicle's missions, fence and rally points and their transfers, on every link."""

    def __init__(self, home: tuple[float, float, float],
                 say: Callable[[int, str], None]) -> None:
        """``home``: lat, lon (deg), alt (m AMSL), mission item 0. ``say(severity, text)``: a
        STATUSTEXT to every link (ArduPilot's GCS_SEND_TEXT)."""
        self.plans = plans.make()
        self.home = home
        self._say = say

    def handle(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        """One MISSION_* message (already known to be for us), answered as ArduPilot does."""
        kind = msg.get_type()
        if kind in ("MISSION_ACK", "MISSION_SET_CURRENT"):
            return  # ArduPilot: a GCS's MISSION_ACK is "not used"; no current item to set
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(msg, peer, src)
            return
        plan = self.plans.get(msg.mission_type)
        if plan is None:
            if kind not in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):  # those: silence
                _ack(peer, src, msg.mission_type, M.MAV_MISSION_UNSUPPORTED)
            return
        getattr(self, "_on_" + kind[8:].lower())(msg, peer, src, plan)

    def update(self) -> None:
        """Ask again for an item not received, end an upload that stalled: call often."""
        now = time.monotonic()
        for plan in self.plans.values():
            if not plan.receiving or plan.peer is None:
                continue
            if now - plan.t_recv > UPLOAD_TIMEOUT_S:
                peer = plan.peer
                self._end(plan)
                _tell(peer, f"{plan.label} upload timeout", M.MAV_SEVERITY_WARNING)
                _ack(peer, plan.dest, plan.kind, M.MAV_MISSION_OPERATION_CANCELLED)
            elif now - plan.t_req > RESEND_S:
                self._request(plan)

    # --- downloads ----------------------------------------------------------------------
    def _on_request_list(self, msg, peer: Peer, src: Source, plan: Plan) -> None:
        if plan.receiving:
            _ack(peer, src, plan.kind, M.MAV_MISSION_DENIED)  # someone is uploading
            return
        peer.send(M.MAVLink_mission_count_message(src[0], src[1], plan.count(), plan.kind))

    def _on_request_int(self, msg, peer: Peer, src: Source, plan: Plan) -> None:
        if plan.receiving:
            _ack(peer, src, plan.kind, M.MAV_MISSION_DENIED)
            return
        item = plan.get(msg.seq, plans.home_item(self.home))
        if isinstance(item, int):
            if item == M.MAV_MISSION_INVALID_SEQUENCE:  # tell the GCS the real size
                peer.send(M.MAVLink_mission_count_message(src[0], src[1], plan.count(),
                                                          plan.kind))
            _ack(peer, src, plan.kind, item)
            return
        peer.send(M.MAVLink_mission_item_int_message(
            src[0], src[1], msg.seq, item.frame, item.command, 0, item.autocontinue,
            *item.params, item.x, item.y, item.z, plan.kind))

    def _on_request(self, msg, peer: Peer, src: Source, plan: Plan) -> None:
        """The float MISSION_REQUEST: answered with MISSION_ITEM (and a warning, once)."""
        item = plan.get(msg.seq, plans.home_item(self.home))
        if isinstance(item, int):
            _ack(peer, src, plan.kind, item)
            return
        x, y = float(item.x), float(item.y)
        if item.command in plans.LOCATION_CMDS:
            x, y = x * 1e-7, y * 1e-7
        if not plan.warned_request:
            plan.warned_request = True
            self._say(M.MAV_SEVERITY_WARNING, "got MISSION_REQUEST; use MISSION_REQUEST_INT!")
        peer.send(M.MAVLink_mission_item_message(
            src[0], src[1], msg.seq, item.frame, item.command, 0, item.autocontinue,
            *item.params, x, y, item.z, plan.kind))

    # --- uploads ------------------------------------------------------------------------
    def _on_count(self, msg, peer: Peer, src: Source, plan: Plan) -> None:
        if not self._cancel(plan, peer, src):
            return
        limit = plans.MAX_ITEMS[plan.kind]
        if msg.count > limit:
            _ack(peer, src, plan.kind, M.MAV_MISSION_NO_SPACE)
            self._say(M.MAV_SEVERITY_WARNING, f"Only {limit} items are supported")
            return
        result = plan.begin(msg.count)
        if result != M.MAV_MISSION_ACCEPTED:
            _ack(peer, src, plan.kind, result)
        elif msg.count == 0:
            self._complete(plan, peer, src)
        else:
            self._start(plan, peer, src, 0, msg.count - 1)

    def _on_write_partial_list(self, msg, peer: Peer, src: Source, plan: Plan) -> None:
        if plan.receiving:
            _ack(peer, src, plan.kind, M.MAV_MISSION_DENIED)
            return
        first, last, n = msg.start_index, msg.end_index, plan.count()
        if not (0 <= first <= n and 0 <= last <= n and last >= first):
            self._say(M.MAV_SEVERITY_WARNING, "Flight plan update rejected")
            _ack(peer, src, plan.kind, M.MAV_MISSION_ERROR)
            return
        result = plan.begin_update()
        if result != M.MAV_MISSION_ACCEPTED:
            _ack(peer, src, plan.kind, result)
            return
        self._start(plan, peer, src, first, last)

    def _on_clear_all(self, msg, peer: Peer, src: Source, plan: Plan) -> None:
        ok = self._cancel(plan, peer, src) and plan.clear()
        _ack(peer, src, plan.kind, M.MAV_MISSION_ACCEPTED if ok else M.MAV_MISSION_ERROR)

    def _on_item(self, msg, peer: Peer, src: Source) -> None:
        item = _item_of(msg)
        if isinstance(item, int):
            _ack(peer, src, msg.mission_type, item)
            return
        if msg.mission_type == M.MAV_MISSION_TYPE_MISSION and msg.current in (2, 3):
            # a guided-mode target or an altitude change: we fly velocity setpoints only
            result = plans.check_mission(item)
            if result == M.MAV_MISSION_ACCEPTED:
                self._say(M.MAV_SEVERITY_WARNING, "Guided position targets not supported")
                result = M.MAV_MISSION_ERROR
            _ack(peer, src, M.MAV_MISSION_TYPE_MISSION, result)
            return
        plan = self.plans.get(msg.mission_type)
        if plan is None:
            _ack(peer, src, msg.mission_type, M.MAV_MISSION_UNSUPPORTED)
            return
        if msg.get_type() == "MISSION_ITEM" and not plan.warned_item:
            plan.warned_item = True
            self._say(M.MAV_SEVERITY_WARNING, "got MISSION_ITEM; GCS should send MISSION_ITEM_INT")
        if not plan.receiving or plan.peer is None:
            _ack(peer, src, plan.kind, M.MAV_MISSION_ERROR)
            return
        link = plan.peer  # ArduPilot answers on the uploading link
        if msg.seq != plan.next:
            _ack(link, src, plan.kind, M.MAV_MISSION_INVALID_SEQUENCE)
            return
        if src != plan.dest:
            _ack(link, src, plan.kind, M.MAV_MISSION_DENIED)
            return
        result = plan.put(msg.seq, item)
        if result != M.MAV_MISSION_ACCEPTED:
            self._end(plan)
            _ack(link, src, plan.kind, result)
            return
        plan.t_recv = time.monotonic()
        plan.next += 1
        if plan.next > plan.last:
            self._complete(plan, link, src)
        else:
            self._request(plan)

    def _cancel(self, plan: Plan, peer: Peer, src: Source) -> bool:
        """True unless another system is uploading this type (then it is DENIED); the same
        system's upload in progress is dropped, as it restarts."""
        if plan.receiving:
            if src != plan.dest:
                _ack(peer, src, plan.kind, M.MAV_MISSION_DENIED)
                return False
            self._end(plan)
        return True

    def _start(self, plan: Plan, peer: Peer, src: Source, first: int, last: int) -> None:
        plan.receiving, plan.peer, plan.dest = True, peer, src
        plan.next, plan.last = first, last
        plan.t_recv = time.monotonic()
        plan.warned_item = plan.warned_request = False
        self._request(plan)

    def _request(self, plan: Plan) -> None:
        if plan.peer is not None:
            plan.peer.send(M.MAVLink_mission_request_message(plan.dest[0], plan.dest[1],
                                                             plan.next, plan.kind))
        plan.t_req = time.monotonic()

    def _complete(self, plan: Plan, peer: Peer, src: Source) -> None:
        result = plan.complete(lambda text: _tell(peer, text), self._say)
        _ack(peer, src, plan.kind, result)
        self._end(plan)

    @staticmethod
    def _end(plan: Plan) -> None:
        plan.abort()
        plan.receiving, plan.peer = False, None


def current_message(missions: Missions) -> mavlink.MAVLink_mission_current_message:
    """MISSION_CURRENT as ArduPilot streams it (EXTENDED_STATUS, with SYS_STATUS): no item being
    flown (seq 0), the mission's items without home, NO_MISSION or NOT_STARTED, no mission mode."""
    count = missions.plans[M.MAV_MISSION_TYPE_MISSION].count()
    state = M.MISSION_STATE_NOT_STARTED if count > 1 else M.MISSION_STATE_NO_MISSION
    return M.MAVLink_mission_current_message(0, max(count - 1, 0), state, 0)
