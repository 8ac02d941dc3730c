"""What the autopilot stores for MISSION, FENCE and RALLY, checked as ArduPilot checks it.

One :class:`Plan` per mission type holds its items and the state of an upload in progress
(:mod:`vehicle.autopilot.mission` runs the protocol over them). The checks are ArduPilot's:
``AP_Mission`` for mission items (NaN and infinite parameters, the commands ArduCopter
stores, locations and their frames, DO_JUMP targets), ``AP_Rally`` for rally points and
``AC_PolyFence_loader`` for fences (polygons, circles, one return point, storage size).
Item 0 of the mission is home. The capacities are ArduCopter SITL's storage.

What is stored is what ArduPilot gives back for the fields it keeps: location frames without
``_INT``, altitudes in whole centimetres, frame 0 for non-location commands; rally points
keep lat, lon, a 16-bit altitude and the frame; fence items their count or radius and lat,
lon. Mission item parameters are kept as uploaded (ArduPilot packs some away).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.autopilot.endpoints import Peer

M = mavlink

# ArduCopter SITL (16 kB storage): 9758 B of mission / 15 B, 690 B of rally / 15 B, 560 B / 8 B
MAX_ITEMS = {M.MAV_MISSION_TYPE_MISSION: 650, M.MAV_MISSION_TYPE_FENCE: 70,
             M.MAV_MISSION_TYPE_RALLY: 46}
FENCE_STORAGE = 560  # bytes
ALT_MAX_M = 83000.0  # LOCATION_ALT_MAX_M: what a Location's altitude field holds

_GLOBAL = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
_RELATIVE = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
_TERRAIN = (M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)


def _cmds(names: str) -> frozenset[int]:
    return frozenset(getattr(M, "MAV_CMD_" + n) for n in names.split())


# Commands whose x, y, z are a location (AP_Mission::stored_in_location)
LOCATION_CMDS = _cmds(
    "NAV_WAYPOINT NAV_LOITER_UNLIM NAV_LOITER_TURNS NAV_LOITER_TIME NAV_LAND NAV_TAKEOFF "
    "NAV_CONTINUE_AND_CHANGE_ALT NAV_LOITER_TO_ALT NAV_SPLINE_WAYPOINT NAV_GUIDED_ENABLE "
    "DO_SET_HOME DO_RETURN_PATH_START DO_LAND_START DO_GO_AROUND DO_SET_ROI_LOCATION DO_SET_ROI "
    "NAV_VTOL_TAKEOFF NAV_VTOL_LAND NAV_PAYLOAD_PLACE NAV_FENCE_POLYGON_VERTEX_INCLUSION "
    "NAV_FENCE_POLYGON_VERTEX_EXCLUSION NAV_FENCE_CIRCLE_INCLUSION NAV_FENCE_CIRCLE_EXCLUSION "
    "NAV_FENCE_RETURN_POINT NAV_RALLY_POINT NAV_ARC_WAYPOINT")
# Every command ArduCopter stores in a mission (AP_Mission::mavlink_int_to_mission_cmd)
MISSION_CMDS = (LOCATION_CMDS - _cmds(
    "NAV_FENCE_POLYGON_VERTEX_INCLUSION NAV_FENCE_POLYGON_VERTEX_EXCLUSION "
    "NAV_FENCE_CIRCLE_INCLUSION NAV_FENCE_CIRCLE_EXCLUSION NAV_FENCE_RETURN_POINT "
    "NAV_RALLY_POINT")) | _cmds(
    "NAV_RETURN_TO_LAUNCH NAV_DELAY CONDITION_DELAY CONDITION_DISTANCE CONDITION_YAW DO_JUMP "
    "DO_JUMP_TAG JUMP_TAG DO_CHANGE_SPEED DO_SET_RELAY DO_REPEAT_RELAY DO_SET_SERVO "
    "DO_REPEAT_SERVO DO_SET_ROI_NONE DO_DIGICAM_CONFIGURE DO_DIGICAM_CONTROL DO_MOUNT_CONTROL "
    "DO_SET_CAM_TRIGG_DIST DO_FENCE_ENABLE DO_AUX_FUNCTION DO_PARACHUTE DO_INVERTED_FLIGHT "
    "DO_GRIPPER DO_GUIDED_LIMITS DO_AUTOTUNE_ENABLE NAV_ALTITUDE_WAIT DO_VTOL_TRANSITION "
    "DO_SET_REVERSE DO_ENGINE_CONTROL NAV_SET_YAW_SPEED DO_WINCH DO_SET_RESUME_REPEAT_DIST "
    "DO_SPRAYER DO_SEND_SCRIPT_MESSAGE NAV_SCRIPT_TIME NAV_ATTITUDE_TIME DO_PAUSE_CONTINUE "
    "DO_GIMBAL_MANAGER_PITCHYAW IMAGE_START_CAPTURE IMAGE_STOP_CAPTURE SET_CAMERA_ZOOM "
    "SET_CAMERA_FOCUS SET_CAMERA_SOURCE VIDEO_START_CAPTURE VIDEO_STOP_CAPTURE "
    "DO_SET_ROI_WPNEXT_OFFSET")
_POLYGONS = _cmds("NAV_FENCE_POLYGON_VERTEX_INCLUSION NAV_FENCE_POLYGON_VERTEX_EXCLUSION")
_CIRCLES = _cmds("NAV_FENCE_CIRCLE_INCLUSION NAV_FENCE_CIRCLE_EXCLUSION")
# params that may be NaN, per command (AP_Mission::sanity_check_params), 0-based
_NAN_OK = {M.MAV_CMD_NAV_WAYPOINT: {3}, M.MAV_CMD_NAV_LOITER_UNLIM: {3},
           M.MAV_CMD_NAV_LAND: {3}, M.MAV_CMD_NAV_TAKEOFF: {3},
           M.MAV_CMD_NAV_ARC_WAYPOINT: {1, 2, 3}, M.MAV_CMD_NAV_VTOL_TAKEOFF: {3},
           M.MAV_CMD_NAV_VTOL_LAND: {2, 3}}
_INVALID_PARAM = (M.MAV_MISSION_INVALID_PARAM1, M.MAV_MISSION_INVALID_PARAM2,
                  M.MAV_MISSION_INVALID_PARAM3, M.MAV_MISSION_INVALID_PARAM4)


@dataclass(frozen=True, slots=True)
class Item:
    """One stored item as MISSION_ITEM_INT carries it (x, y in degE7 for a location)."""

    command: int
    frame: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float
    autocontinue: int = 1


def latlon_ok(x: int, y: int) -> int:
    if abs(x) > 90e7:
        return M.MAV_MISSION_INVALID_PARAM5_X
    if abs(y) > 180e7:
        return M.MAV_MISSION_INVALID_PARAM6_Y
    return M.MAV_MISSION_ACCEPTED


def _location_frame(frame: int) -> int | None:
    """The frame ArduPilot stores and sends back for a location (None: not accepted)."""
    if frame in _GLOBAL or frame == M.MAV_FRAME_MISSION:
        return M.MAV_FRAME_GLOBAL
    if frame in _RELATIVE:
        return M.MAV_FRAME_GLOBAL_RELATIVE_ALT
    if frame in _TERRAIN:
        return M.MAV_FRAME_GLOBAL_TERRAIN_ALT
    return None


class Plan:
    """One mission type: its stored items and its upload state (ArduPilot's protocol object)."""

    kind = M.MAV_MISSION_TYPE_MISSION
    label = "Mission"

    def __init__(self) -> None:
        self.items: list[Item] = []
        self.receiving = False
        self.peer: Peer | None = None
        self.dest = (0, 0)
        self.next = self.last = 0
        self.t_recv = self.t_req = 0.0
        self.warned_item = self.warned_request = False

    def count(self) -> int:
        return len(self.items)

    def get(self, seq: int, home: Item) -> Item | int:
        return self.items[seq] if seq < len(self.items) else M.MAV_MISSION_INVALID_SEQUENCE

    def begin(self, count: int) -> int:  # allocate, truncate
        del self.items[count:]
        return M.MAV_MISSION_ACCEPTED

    def begin_update(self) -> int:
        return M.MAV_MISSION_ACCEPTED

    def put(self, seq: int, item: Item) -> int:
        raise NotImplementedError

    def complete(self, tell: Callable[[str], None], say: Callable[[int, str], None]) -> int:
        return M.MAV_MISSION_ACCEPTED

    def abort(self) -> None:
        """Free what an upload held (ArduPilot's free_upload_resources)."""

    def clear(self) -> bool:
        self.items = []
        return True


class _Waypoints(Plan):
    """The mission: item 0 is home; items are replaced or appended as they arrive."""

    def __init__(self) -> None:
        super().__init__()
        self.items.append(home_item((0.0, 0.0, 0.0)))  # home's slot: home is set at boot

    def get(self, seq: int, home: Item) -> Item | int:
        if seq == 0:
            return home  # always readable, even with no mission
        return super().get(seq, home)

    def put(self, seq: int, item: Item) -> int:
        ok = check_mission(item)
        if ok != M.MAV_MISSION_ACCEPTED:
            return ok
        if item.command == M.MAV_CMD_DO_JUMP:
            target = int(item.params[0])
            if target == 0 or (target >= self.count() and target > self.last):
                return M.MAV_MISSION_ERROR
        item = _stored(item)
        if seq < self.count():
            if seq:  # writing index 0 (home) "succeeds" and changes nothing
                self.items[seq] = item
        elif seq == self.count():
            if not self.items:
                self.items.append(item)  # home's slot, overwritten by the next item
            self.items.append(item)
        else:
            return M.MAV_MISSION_ERROR
        return M.MAV_MISSION_ACCEPTED

    def complete(self, tell: Callable[[str], None], say: Callable[[int, str], None]) -> int:
        tell("Flight plan received")
        return M.MAV_MISSION_ACCEPTED


class _Rally(Plan):
    """Rally points: lat, lon, a 16-bit altitude and its frame, as AP_Rally stores them."""

    kind = M.MAV_MISSION_TYPE_RALLY
    label = "Rally"

    def get(self, seq: int, home: Item) -> Item | int:
        item = super().get(seq, home)
        if isinstance(item, Item) and item.x == 0 and item.y == 0:
            return M.MAV_MISSION_INVALID_SEQUENCE  # AP_Rally's sanity check
        return item

    def put(self, seq: int, item: Item) -> int:
        if item.command != M.MAV_CMD_NAV_RALLY_POINT:
            return M.MAV_MISSION_UNSUPPORTED
        ok = latlon_ok(item.x, item.y)
        if ok != M.MAV_MISSION_ACCEPTED:
            return ok
        if not -32768.0 <= item.z <= 32767.0:
            return M.MAV_MISSION_INVALID_PARAM7
        frame = _location_frame(item.frame)
        if frame is None or item.frame == M.MAV_FRAME_MISSION:
            return M.MAV_MISSION_UNSUPPORTED_FRAME
        item = Item(item.command, frame, (0.0,) * 4, item.x, item.y, float(int(item.z)), 0)
        if seq < self.count():
            self.items[seq] = item
        elif seq == self.count() < MAX_ITEMS[self.kind]:
            self.items.append(item)
        else:
            return M.MAV_MISSION_ERROR
        return M.MAV_MISSION_ACCEPTED


class _Fence(Plan):
    """The fence: an upload fills a new list, checked and stored whole at the end."""

    kind = M.MAV_MISSION_TYPE_FENCE
    label = "Fence"

    def __init__(self) -> None:
        super().__init__()
        self.new: list[Item | None] | None = None

    def count(self) -> int:
        return len(self.new) if self.receiving and self.new is not None else len(self.items)

    def begin(self, count: int) -> int:
        self.new = [None] * count
        return M.MAV_MISSION_ACCEPTED

    def begin_update(self) -> int:
        self.new = [None] * len(self.items)
        return M.MAV_MISSION_ACCEPTED

    def put(self, seq: int, item: Item) -> int:
        if self.new is None or seq >= len(self.new):
            return M.MAV_MISSION_INVALID_SEQUENCE
        if _location_frame(item.frame) is None or item.frame == M.MAV_FRAME_MISSION:
            return M.MAV_MISSION_UNSUPPORTED_FRAME
        p1 = item.params[0]
        if item.command in _POLYGONS:
            if p1 > 255:
                return M.MAV_MISSION_INVALID_PARAM1
            p1 = float(int(p1)) if math.isfinite(p1) and p1 >= 0 else 0.0  # a uint8 count
        elif item.command == M.MAV_CMD_NAV_FENCE_RETURN_POINT:
            p1 = 0.0
        elif item.command not in _CIRCLES:
            return M.MAV_MISSION_UNSUPPORTED
        self.new[seq] = Item(item.command, 0, (p1, 0.0, 0.0, 0.0), item.x, item.y, 0.0, 0)
        return M.MAV_MISSION_ACCEPTED

    def complete(self, tell: Callable[[str], None], say: Callable[[int, str], None]) -> int:
        new = [old if n is None else n for n, old in
               zip(self.new or [], self.items + [None] * len(self.new or []), strict=False)]
        if any(n is None for n in new):
            say(M.MAV_SEVERITY_INFO, f"Error replacing item ({new.index(None)})")
            return M.MAV_MISSION_ERROR
        if not _fence_valid(new, say):
            say(M.MAV_SEVERITY_WARNING, "Fence validation failed")
            return M.MAV_MISSION_ERROR
        if _fence_bytes(new) > FENCE_STORAGE:
            say(M.MAV_SEVERITY_WARNING, "Fence exceeds storage size")
            return M.MAV_MISSION_ERROR
        self.items = new
        return M.MAV_MISSION_ACCEPTED

    def abort(self) -> None:
        self.new = None


def check_mission(item: Item) -> int:
    """AP_Mission's checks of a mission item: NaN/inf params, command, location, frame."""
    nan_ok = _NAN_OK.get(item.command, set())
    for i, p in enumerate(item.params):
        if math.isinf(p) or (math.isnan(p) and i not in nan_ok):
            return _INVALID_PARAM[i]
    if item.command in (0, 1):
        return M.MAV_MISSION_INVALID
    if item.command not in MISSION_CMDS:
        return M.MAV_MISSION_UNSUPPORTED
    if item.command == M.MAV_CMD_NAV_WAYPOINT and not 0.0 <= item.params[0] <= 65535.0:
        return M.MAV_MISSION_INVALID_PARAM1  # the delay, a uint16 of seconds
    if item.command in LOCATION_CMDS:
        ok = latlon_ok(item.x, item.y)
        if ok != M.MAV_MISSION_ACCEPTED:
            return ok
        if math.isnan(item.z) or abs(item.z) >= ALT_MAX_M:
            return M.MAV_MISSION_INVALID_PARAM7
        if _location_frame(item.frame) is None:
            return M.MAV_MISSION_UNSUPPORTED_FRAME
    return M.MAV_MISSION_ACCEPTED


def _stored(item: Item) -> Item:
    """As ArduPilot gives the item back: location frames without _INT, altitude in whole cm,
    other commands in frame 0, autocontinue 1."""
    if item.command in LOCATION_CMDS:
        frame, z = _location_frame(item.frame), math.trunc(item.z * 100.0) / 100.0
        return replace(item, frame=frame, z=z, autocontinue=1)
    return replace(item, frame=0, autocontinue=1)


def _fence_valid(items: list[Item], say: Callable[[int, str], None]) -> bool:
    """AC_PolyFence_loader::validate_fence: polygon runs, radii, one return point, lat/lon."""
    want, left, first, returns = None, 0, 0, 0
    for it in items:
        if it.command in _POLYGONS:
            n = int(it.params[0])
            if n < 3:
                say(M.MAV_SEVERITY_WARNING, f"Invalid vertex count ({n})")
                return False
            if left == 0:
                want, left, first = it.command, n, n
            elif it.command != want or n != first:
                say(M.MAV_SEVERITY_WARNING, "Received incorrect vertex type or count")
                return False
            left -= 1
        elif left:
            say(M.MAV_SEVERITY_WARNING, "Received incorrect type")
            return False
        elif it.command in _CIRCLES and not it.params[0] > 0.0:
            say(M.MAV_SEVERITY_WARNING, "Non-positive circle radius")
            return False
        elif it.command == M.MAV_CMD_NAV_FENCE_RETURN_POINT:
            returns += 1
            if returns > 1:
                say(M.MAV_SEVERITY_WARNING, "Multiple return points")
                return False
        if latlon_ok(it.x, it.y) != M.MAV_MISSION_ACCEPTED:
            say(M.MAV_SEVERITY_WARNING, "Bad lat or lon")
            return False
    if left:
        say(M.MAV_SEVERITY_INFO, "Incorrect item count")
        return False
    return True


def _fence_bytes(items: list[Item]) -> int:
    """Storage the fence takes: header, then per polygon type + count + 8 B per vertex, per
    circle type + 12 B, per return point type + 8 B."""
    total, i = 4, 0
    while i < len(items):
        it = items[i]
        if it.command in _POLYGONS:
            n = int(it.params[0])
            total, i = total + 2 + 8 * n, i + n
            continue
        total += 13 if it.command in _CIRCLES else 9
        i += 1
    return total


def make() -> dict[int, Plan]:
    """A fresh plan per mission type (MAV_MISSION_TYPE -> plan), as the vehicle boots."""
    return {p.kind: p for p in (_Waypoints(), _Fence(), _Rally())}


def home_item(home: tuple[float, float, float]) -> Item:
    """Mission item 0 as ArduPilot sends it: a waypoint at home, absolute altitude in cm."""
    lat, lon, alt = home
    return Item(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL, (0.0,) * 4, round(lat * 1e7),
                round(lon * 1e7), round(alt * 100.0) / 100.0, 1)
