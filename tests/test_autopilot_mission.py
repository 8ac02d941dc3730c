"""Missions, fence, rally points and home over real sockets, answered as ArduPilot answers them.

Each test opens an autopilot on a free loopback port and talks to it with plain pymavlink
clients, stepping the simulation in the test's own thread. Expected values come from
ArduPilot's MissionItemProtocol (item 0 is home, MISSION_REQUEST asks for each item, an item
out of order gets INVALID_SEQUENCE, ...) and from numbers written out below.
"""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as v20

from vehicle.autopilot import DEFAULT_HOME, Autopilot, mission

pytestmark = pytest.mark.timeout(60)

M = v20
PERIOD = 0.05
MIS, FENCE, RALLY = M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY
HOME_X, HOME_Y = -353632610, 1491652300  # DEFAULT_HOME in degE7, rounded by hand
WANTED = ("MISSION_", "STATUSTEXT", "COMMAND_ACK", "HOME_POSITION", "GPS_GLOBAL_ORIGIN")


class Link:
    """One pymavlink ground station; ``next`` steps the simulation until a reply arrives."""

    def __init__(self, ap: Autopilot, source_system: int = 255) -> None:
        port = int(ap.urls[0].rsplit(":", 1)[1])
        self.ap = ap
        self.c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=source_system)
        # a MAVLink 2 codec of its own (mission_type is a MAVLink 2 field): pymavlink's
        # auto-switch is process-wide and may already have happened
        self.c.mav = v20.MAVLink(self.c, srcSystem=source_system, srcComponent=0)
        self.c.mav.robust_parsing = True
        self.c.first_byte, self.c.WIRE_PROTOCOL_VERSION = False, "2.0"
        self.mav = self.c.mav
        self.log: list = []
        assert self.next("HEARTBEAT", 2.0) is not None

    def drain(self) -> None:
        while (m := self.c.recv_match(blocking=False)) is not None:
            if m.get_type().startswith(WANTED) or m.get_type() == "HEARTBEAT":
                self.log.append(m)

    def next(self, mtype: str, seconds: float = 1.0):
        """The first not yet consumed message of ``mtype`` (consumed), stepping for it."""
        for _ in range(round(seconds / PERIOD) + 1):
            self.drain()
            for i, m in enumerate(self.log):
                if m.get_type() == mtype:
                    return self.log.pop(i)
            self.ap.step(PERIOD)
        return None

    def quiet(self, seconds: float = 0.3) -> list:
        """Everything mission-related that arrives in ``seconds`` of simulation."""
        self.log.clear()
        for _ in range(round(seconds / PERIOD)):
            self.ap.step(PERIOD)
            self.drain()
        return [m for m in self.log if m.get_type().startswith("MISSION_")]

    def texts(self) -> list[str]:
        self.drain()
        return [m.text for m in self.log if m.get_type() == "STATUSTEXT"]

    def count(self, kind: int = MIS) -> int:
        self.mav.mission_request_list_send(1, 1, kind)
        return self.next("MISSION_COUNT").count

    def read(self, seq: int, kind: int = MIS):
        self.mav.mission_request_int_send(1, 1, seq, kind)
        return self.next("MISSION_ITEM_INT")

    def item(self, seq: int, it: tuple, kind: int = MIS) -> None:
        command, frame, params, x, y, z = it
        self.mav.mission_item_int_send(1, 1, seq, frame, command, 0, 1, *params, x, y, z, kind)

    def upload(self, items: list[tuple], kind: int = MIS) -> int:
        """Upload as a GCS does (answering each MISSION_REQUEST); the final ACK's result."""
        self.mav.mission_count_send(1, 1, len(items), kind)
        while True:
            self.drain()
            ack = next((m for m in self.log if m.get_type() == "MISSION_ACK"), None)
            if ack is not None:
                self.log.remove(ack)
                assert ack.mission_type == kind
                return ack.type
            req = self.next("MISSION_REQUEST", 0.1)
            if req is not None:
                assert (req.mission_type, req.target_system) == (kind, self.c.source_system)
                self.item(req.seq, items[req.seq], kind)


@pytest.fixture
def gcs(ap):
    link = Link(ap)
    yield link
    link.c.close()


def wp(x: int, y: int, z: float, frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
       command: int = M.MAV_CMD_NAV_WAYPOINT, params=(0.0, 0.0, 0.0, 0.0)) -> tuple:
    return (command, frame, params, x, y, z)


THREE = [wp(1, 2, 3.0, M.MAV_FRAME_GLOBAL),  # item 0: home's slot, not kept
         wp(-353632000, 1491652000, 10.0, command=M.MAV_CMD_NAV_TAKEOFF),
         wp(-353631000, 1491653000, 15.25, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            params=(2.0, 0.0, 0.0, 0.0))]


def test_a_fresh_vehicle_has_home_only_and_serves_it(gcs, ap) -> None:
    assert (gcs.count(MIS), gcs.count(FENCE), gcs.count(RALLY)) == (1, 0, 0)
    home = gcs.read(0)
    assert (home.seq, home.command, home.frame, home.mission_type) == (0, 16, 0, MIS)
    assert (home.x, home.y, home.z, home.autocontinue) == (HOME_X, HOME_Y, DEFAULT_HOME[2], 1)
    assert (home.target_system, home.target_component) == (255, 0)
    cur = mission.current_message(ap._missions)
    assert (cur.seq, cur.total, cur.mission_state) == (0, 0, M.MISSION_STATE_NO_MISSION)


def test_three_items_uploaded_read_back_as_ardupilot_gives_them(gcs, ap) -> None:
    assert gcs.upload(THREE) == M.MAV_MISSION_ACCEPTED
    assert "Flight plan received" in gcs.texts()
    assert gcs.count() == 3
    assert (gcs.read(0).x, gcs.read(0).y) == (HOME_X, HOME_Y)  # item 0 is home, always
    one, two = gcs.read(1), gcs.read(2)
    assert (one.command, one.frame, one.x, one.y, one.z) == (22, 3, -353632000, 1491652000, 10.0)
    # GLOBAL_RELATIVE_ALT_INT comes back as GLOBAL_RELATIVE_ALT, as ArduPilot stores it
    assert (two.command, two.frame, two.param1, two.x, two.y) == (16, 3, 2.0, -353631000,
                                                                  1491653000)
    assert two.z == pytest.approx(15.25)
    cur = mission.current_message(ap._missions)
    assert (cur.total, cur.mission_state) == (2, M.MISSION_STATE_NOT_STARTED)
    # a seq past the end: MISSION_COUNT (the real size), then INVALID_SEQUENCE
    gcs.mav.mission_request_int_send(1, 1, 3, MIS)
    assert gcs.next("MISSION_COUNT").count == 3
    assert gcs.next("MISSION_ACK").type == M.MAV_MISSION_INVALID_SEQUENCE
    # the GCS's closing MISSION_ACK of a download: consumed, nothing answers it
    gcs.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, MIS)
    assert gcs.quiet() == []


def test_an_item_out_of_order_gets_invalid_sequence_and_the_upload_goes_on(gcs) -> None:
    gcs.mav.mission_count_send(1, 1, 3, MIS)
    assert gcs.next("MISSION_REQUEST").seq == 0
    gcs.item(0, THREE[0])
    assert gcs.next("MISSION_REQUEST").seq == 1
    gcs.item(2, THREE[2])  # wrong: 1 was asked for
    ack = gcs.next("MISSION_ACK")
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_INVALID_SEQUENCE, MIS)
    gcs.item(1, THREE[1])
    assert gcs.next("MISSION_REQUEST").seq == 2
    gcs.item(2, THREE[2])
    assert gcs.next("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert gcs.count() == 3


@pytest.mark.parametrize("kind, limit", [(MIS, 650), (FENCE, 70), (RALLY, 46)])
def test_more_items_than_storage_is_no_space(gcs, kind, limit) -> None:
    gcs.mav.mission_count_send(1, 1, limit + 1, kind)
    assert gcs.next("MISSION_ACK").type == M.MAV_MISSION_NO_SPACE
    assert f"Only {limit} items are supported" in gcs.texts()


@pytest.mark.parametrize("item, result", [
    (wp(1, 2, 3.0, M.MAV_FRAME_LOCAL_NED), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (wp(1, 2, 3.0, params=(-1.0, 0.0, 0.0, 0.0)), M.MAV_MISSION_INVALID_PARAM1),  # delay < 0
    (wp(1, 2, 3.0, params=(0.0, math.inf, 0.0, 0.0)), M.MAV_MISSION_INVALID_PARAM2),
    (wp(910000000, 2, 3.0), M.MAV_MISSION_INVALID_PARAM5_X),  # 91 deg
    (wp(1, 1810000000, 3.0), M.MAV_MISSION_INVALID_PARAM6_Y),
    (wp(1, 2, math.nan), M.MAV_MISSION_INVALID_PARAM7),
    (wp(1, 2, 3.0, command=31000), M.MAV_MISSION_UNSUPPORTED),
    (wp(0, 0, 0.0, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_JUMP), M.MAV_MISSION_ERROR),  # to 0
])
def test_a_bad_item_is_refused_with_its_reason_and_ends_the_upload(gcs, item, result) -> None:
    assert gcs.upload([THREE[0], item, THREE[2]]) == result
    gcs.item(2, THREE[2])  # the upload is over: an item now is an ERROR
    assert gcs.next("MISSION_ACK").type == M.MAV_MISSION_ERROR
    assert gcs.count() == 1  # home only: item 0 is not kept, item 1 was refused


def test_an_unknown_mission_type_is_unsupported(gcs) -> None:
    gcs.mav.mission_request_list_send(1, 1, 5)
    ack = gcs.next("MISSION_ACK")
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_UNSUPPORTED, 5)


def test_while_one_gcs_uploads_another_is_denied(gcs, ap) -> None:
    other = Link(ap, source_system=254)
    try:
        gcs.mav.mission_count_send(1, 1, 2, MIS)
        assert gcs.next("MISSION_REQUEST").seq == 0
        other.mav.mission_count_send(1, 1, 2, MIS)
        assert other.next("MISSION_ACK").type == M.MAV_MISSION_DENIED
        other.mav.mission_request_list_send(1, 1, MIS)
        assert other.next("MISSION_ACK").type == M.MAV_MISSION_DENIED
        other.mav.mission_clear_all_send(1, 1, MIS)  # ArduPilot: DENIED, then ERROR
        assert [other.next("MISSION_ACK").type for _ in range(2)] == [M.MAV_MISSION_DENIED,
                                                                     M.MAV_MISSION_ERROR]
        gcs.item(0, THREE[0])
        assert gcs.next("MISSION_REQUEST").seq == 1
        gcs.item(1, THREE[1])
        assert gcs.next("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
        assert other.count() == 2
    finally:
        other.c.close()


def test_clear_all_leaves_no_mission_but_home(gcs) -> None:
    assert gcs.upload(THREE) == M.MAV_MISSION_ACCEPTED
    gcs.mav.mission_clear_all_send(1, 1, MIS)
    ack = gcs.next("MISSION_ACK")
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, MIS)
    assert gcs.count() == 0  # ArduPilot: no items until home is next written
    assert gcs.read(0).x == HOME_X


def test_a_stalled_upload_is_asked_again_then_cancelled(gcs, ap, monkeypatch) -> None:
    monkeypatch.setattr(mission, "UPLOAD_TIMEOUT_S", 0.6)
    monkeypatch.setattr(mission, "RESEND_S", 0.2)
    gcs.mav.mission_count_send(1, 1, 2, MIS)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.0:  # the protocol's clock is the wall clock
        ap.keepalive()
        gcs.drain()
        time.sleep(0.01)
    requests = [m for m in gcs.log if m.get_type() == "MISSION_REQUEST"]
    assert {m.seq for m in requests} == {0}
    assert 3 <= len(requests) <= 4  # at 0, then every 0.2 s until 0.6 s
    ack = gcs.next("MISSION_ACK")
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_OPERATION_CANCELLED, MIS)
    assert "Mission upload timeout" in gcs.texts()
    assert gcs.count() == 1  # free again, nothing stored


def fence_vertex(x: int, y: int, n: float = 4.0) -> tuple:
    return (M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_FRAME_GLOBAL_INT,
            (n, 0.0, 0.0, 0.0), x, y, 0.0)


SQUARE = [fence_vertex(HOME_X - 1000, HOME_Y - 1000), fence_vertex(HOME_X - 1000, HOME_Y + 1000),
          fence_vertex(HOME_X + 1000, HOME_Y + 1000), fence_vertex(HOME_X + 1000, HOME_Y - 1000),
          (M.MAV_CMD_NAV_FENCE_RETURN_POINT, M.MAV_FRAME_GLOBAL_INT, (0.0,) * 4, HOME_X, HOME_Y,
           0.0)]


def test_a_fence_is_stored_whole_or_not_at_all(gcs) -> None:
    assert gcs.upload(SQUARE, FENCE) == M.MAV_MISSION_ACCEPTED
    assert gcs.count(FENCE) == 5
    first, ret = gcs.read(0, FENCE), gcs.read(4, FENCE)
    assert (first.command, first.param1, first.x, first.y, first.frame) == (
        5001, 4.0, HOME_X - 1000, HOME_Y - 1000, 0)
    assert (ret.command, ret.x, ret.autocontinue) == (5000, HOME_X, 0)
    # a polygon of 2 vertices: every item accepted, the fence refused at the end
    assert gcs.upload([fence_vertex(HOME_X, HOME_Y, 2.0)] * 2, FENCE) == M.MAV_MISSION_ERROR
    assert {"Invalid vertex count (2)", "Fence validation failed"} <= set(gcs.texts())
    assert gcs.count(FENCE) == 5  # the old fence stays


def test_rally_points_keep_a_whole_metre_altitude(gcs) -> None:
    point = (M.MAV_CMD_NAV_RALLY_POINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0.0,) * 4,
             HOME_X + 500, HOME_Y, 30.7)
    assert gcs.upload([point, point], RALLY) == M.MAV_MISSION_ACCEPTED
    got = gcs.read(1, RALLY)
    assert (got.command, got.frame, got.x, got.z, got.autocontinue) == (
        5100, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, HOME_X + 500, 30.0, 0)
    assert gcs.upload([wp(1, 2, 3.0)], RALLY) == M.MAV_MISSION_UNSUPPORTED


def test_float_mission_item_and_request_work_with_a_warning(gcs) -> None:
    gcs.mav.mission_count_send(1, 1, 2, MIS)
    for seq in (0, 1):
        assert gcs.next("MISSION_REQUEST").seq == seq
        gcs.mav.mission_item_send(1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1,
                                  0, 0, 0, 0, -35.5, 149.25, 20.0, MIS)
    assert gcs.next("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert gcs.read(1).x == -355000000  # -35.5 deg x 1e7
    gcs.mav.mission_request_send(1, 1, 1, MIS)
    item = gcs.next("MISSION_ITEM")
    assert (item.x, item.y, item.z) == pytest.approx((-35.5, 149.25, 20.0))
    texts = gcs.texts()
    assert "got MISSION_ITEM; GCS should send MISSION_ITEM_INT" in texts
    assert "got MISSION_REQUEST; use MISSION_REQUEST_INT!" in texts


def test_a_partial_write_replaces_one_item(gcs) -> None:
    assert gcs.upload(THREE) == M.MAV_MISSION_ACCEPTED
    gcs.mav.mission_write_partial_list_send(1, 1, 2, 2, MIS)
    assert gcs.next("MISSION_REQUEST").seq == 2
    gcs.item(2, wp(-353630000, 1491650000, 7.0))
    assert gcs.next("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert (gcs.count(), gcs.read(2).x, gcs.read(2).z) == (3, -353630000, 7.0)
    gcs.mav.mission_write_partial_list_send(1, 1, 2, 4, MIS)  # past the end
    assert gcs.next("MISSION_ACK").type == M.MAV_MISSION_ERROR


def test_home_is_answered_to_get_home_position_and_request_message(gcs) -> None:
    gcs.log.clear()
    gcs.mav.command_long_send(1, 1, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
    gcs.quiet(0.2)  # ArduPilot sends both at once from the handler, so before the ACK
    order = [m.get_type() for m in gcs.log if m.get_type() in ("HOME_POSITION",
                                                              "GPS_GLOBAL_ORIGIN", "COMMAND_ACK")]
    assert order == ["HOME_POSITION", "GPS_GLOBAL_ORIGIN", "COMMAND_ACK"]
    ack = gcs.next("COMMAND_ACK")
    assert (ack.command, ack.result) == (M.MAV_CMD_GET_HOME_POSITION, M.MAV_RESULT_ACCEPTED)
    home, origin = gcs.next("HOME_POSITION"), gcs.next("GPS_GLOBAL_ORIGIN")
    assert (home.latitude, home.longitude, home.altitude) == (HOME_X, HOME_Y, 584000)
    assert (origin.latitude, origin.longitude, origin.altitude) == (HOME_X, HOME_Y, 584000)
    for msg_id, name in ((M.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION"),
                         (M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, "GPS_GLOBAL_ORIGIN")):
        gcs.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)
        assert gcs.next("COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED
        assert gcs.next(name).latitude == HOME_X
