"""MAVLink 2 signing under attack from a hostile local client, over real loopback sockets.

Each test is one attack from the security review. The attacker has no key: its "signed"
packets carry a signature it cannot compute (a valid packet with its signature bytes
flipped, or one signed with another key). What must hold (the MAVLink 2 signing spec): a
packet whose signature fails changes nothing; timestamps are kept per (link id, system,
component) stream and per connection, in a bounded table; a stream only moves forward.
Streams are keyed (link id, system, component), as pymavlink keys them.
"""

from __future__ import annotations

import hashlib
import socket
import subprocess
import sys
import threading
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_autopilot_protocol import PERIOD, Session, port_of, request_streams, take_off

from bee_sitl.flight.onboard import Link
from vehicle import Quadrotor
from vehicle.autopilot import Autopilot
from vehicle.autopilot.link import MAX_STREAMS, signing_key, signing_now

pytestmark = pytest.mark.timeout(60)

M = mavutil.mavlink
PASSPHRASE = "hive-secret"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()
FAR_FUTURE = 2**48 - 1  # the largest 6-byte timestamp: "2^48" in the review
FLY = (1, 191)  # the onboard client's system and component (bee_sitl/flight/onboard.py)


def codec(key: bytes | None, system: int = 1, component: int = 191, link_id: int = 0,
          timestamp: int | None = None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = signing_now() if timestamp is None else timestamp
    return mav


def arm_packet(mav: mavlink.MAVLink) -> bytes:
    """A COMMAND_LONG arm, packed (and signed, if ``mav`` signs) by ``mav``."""
    msg = mavlink.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                               1, 0, 0, 0, 0, 0, 0)
    return bytes(msg.pack(mav))


def forged(buf: bytes) -> bytes:
    """``buf`` with its signature corrupted: what an attacker without the key can send."""
    return buf[:-6] + bytes(b ^ 0x5A for b in buf[-6:])


def fly_client(ap: Autopilot) -> Session:
    """A signed client on fly's stream (system 1, component 191), as onboard.Link sets it up."""
    c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port_of(ap)}", source_system=FLY[0],
                                   source_component=FLY[1])
    s = Session(ap, c)
    assert s.heartbeat() is not None
    c.setup_signing(KEY, sign_outgoing=True)
    return s


def peer_of(ap: Autopilot, n_before: int):
    """The peer that connected after the first ``n_before`` ones."""
    return ap._links.peers[n_before]


def pump(ap: Autopilot, seconds: float = 0.3) -> None:
    """Let the autopilot read what is in flight (simulated time stands still)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        ap.poll()
        time.sleep(0.005)


def raw_client(ap: Autopilot) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port_of(ap)))
    pump(ap, 0.1)  # accepted
    return sock


@pytest.fixture
def ap():
    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0", signing_key=PASSPHRASE)
    yield ap
    ap.close()


def test_forged_far_future_timestamp_does_not_block_flys_setpoints(ap):
    s = fly_client(ap)
    try:
        request_streams(s)
        take_off(s)
        link_id = s.c.mav.signing.link_id
        before = ap.signing_rejected
        poison = forged(arm_packet(codec(KEY, *FLY, link_id=link_id, timestamp=FAR_FUTURE)))
        s.c.write(poison * 3)
        pump(ap)
        assert ap.signing_rejected == before + 3
        stored = peer_of(ap, 0).mav.signing.stream_timestamps
        assert all(ts < FAR_FUTURE for ts in stored.values())
        got = ap.setpoints_received
        s.run(10 * PERIOD, {"vx": 1.0})
        assert ap.setpoints_received == got + 10  # every genuine setpoint still gets through
        assert ap.signing_rejected == before + 3
    finally:
        s.c.close()


def test_forged_packets_on_another_connection_leave_this_one_alone(ap):
    s = fly_client(ap)
    attacker = raw_client(ap)
    try:
        link_id = s.c.mav.signing.link_id
        poison = arm_packet(codec(KEY, *FLY, link_id=link_id, timestamp=FAR_FUTURE))
        attacker.sendall(forged(poison) * 5)
        # even a correctly signed one there (a key holder) moves only that connection's stream
        attacker.sendall(poison)
        pump(ap)
        mine, theirs = peer_of(ap, 0).mav.signing, peer_of(ap, 1).mav.signing
        assert list(theirs.stream_timestamps.values()) == [FAR_FUTURE]
        assert all(ts < FAR_FUTURE for ts in mine.stream_timestamps.values())
        ack = s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and ap.quad.armed
    finally:
        attacker.close()
        s.c.close()


def test_flood_of_forged_and_new_streams_keeps_the_table_bounded(ap):
    attacker = raw_client(ap)
    try:
        # 391 (system, component) headers x 256 link ids = 100,096 distinct forged streams; the
        # link id sits after the CRC, so only the header needs packing anew
        n, before = 0, ap.signing_rejected
        for i in range(391):
            base = forged(arm_packet(codec(KEY, 2 + i // 200, i % 200, timestamp=FAR_FUTURE)))
            burst = b"".join(base[:-13] + bytes([link]) + base[-12:] for link in range(256))
            attacker.sendall(burst)
            n += 256
            ap.poll()
        pump(ap, 0.2)
        assert ap.signing_rejected == before + n == before + 100_096
        table = peer_of(ap, 0).mav.signing.stream_timestamps
        assert len(table) == 0  # nothing stored for a packet without the key
        # a key holder opening stream after stream: the table keeps the newest MAX_STREAMS
        for link in range(200):
            attacker.sendall(arm_packet(codec(KEY, 3, 7, link_id=link)))
        pump(ap)
        assert len(table) == MAX_STREAMS
        assert sorted(k[0] for k in table) == list(range(200 - MAX_STREAMS, 200))
    finally:
        attacker.close()


def test_replayed_packet_is_refused(ap):
    s = fly_client(ap)
    try:
        link_id = s.c.mav.signing.link_id
        genuine = arm_packet(codec(KEY, *FLY, link_id=link_id, timestamp=signing_now() + 10**6))
        before = ap.signing_rejected
        s.c.write(genuine)
        assert s.until(lambda m: m.get_type() == "COMMAND_ACK", 1.0).result == 0
        s.c.write(genuine)  # the same bytes, same timestamp, again
        pump(ap)
        assert ap.signing_rejected == before + 1
        assert not [m for m in s.drain() if m.get_type() == "COMMAND_ACK"]
    finally:
        s.c.close()


def test_wrongly_keyed_packet_is_refused_and_stores_nothing(ap):
    s = fly_client(ap)
    try:
        link_id = s.c.mav.signing.link_id
        wrong = arm_packet(codec(b"\x01" * 32, *FLY, link_id=link_id, timestamp=FAR_FUTURE))
        before = ap.signing_rejected
        s.c.write(wrong)
        pump(ap)
        assert ap.signing_rejected == before + 1 and not ap.quad.armed
        assert all(ts < FAR_FUTURE for ts in peer_of(ap, 0).mav.signing.stream_timestamps.values())
        ack = s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    finally:
        s.c.close()


def test_a_new_stream_more_than_a_minute_old_is_refused(ap):
    s = fly_client(ap)
    try:
        stale = arm_packet(codec(KEY, *FLY, link_id=200, timestamp=signing_now() - 61 * 100_000))
        before = ap.signing_rejected
        s.c.write(stale)
        pump(ap)
        assert ap.signing_rejected == before + 1 and not ap.quad.armed
        fresh = arm_packet(codec(KEY, *FLY, link_id=201, timestamp=signing_now() - 50 * 100_000))
        s.c.write(fresh)
        assert s.until(lambda m: m.get_type() == "COMMAND_ACK", 1.0).result == 0
    finally:
        s.c.close()


def test_fly_side_forged_packet_does_not_poison_flys_table():
    """A forged packet reaching fly (here: from its own server socket) changes nothing."""
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    sim = codec(KEY, 1, 1, link_id=3)
    hb = mavlink.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                           0, 0, M.MAV_STATE_STANDBY, 3)
    conns = []

    def serve() -> None:
        conn, _ = server.accept()
        conns.append(conn)
        conn.sendall(bytes(hb.pack(sim)))

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    link = Link(f"tcp:127.0.0.1:{port}", timeout=5.0, signing_key=KEY)
    t.join(5.0)
    try:
        poison = codec(KEY, 1, 1, link_id=3, timestamp=FAR_FUTURE)
        conns[0].sendall(forged(bytes(hb.pack(poison))) + bytes(hb.pack(sim)))
        deadline, got = time.monotonic() + 2.0, None
        while got is None and time.monotonic() < deadline:
            got = link.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
        assert got is not None and got.get_signed()  # the genuine one after the forgery
        assert all(ts < FAR_FUTURE for ts in link.conn.mav.signing.stream_timestamps.values())
    finally:
        link.conn.close()
        for c in conns:
            c.close()
        server.close()


def test_empty_passphrase_is_refused_in_one_line():
    msg = ("--signing-key '': an empty passphrase would turn signing off; give a passphrase "
           "or leave the option out")
    with pytest.raises(ValueError) as e:
        signing_key("")
    assert str(e.value) == msg
    with pytest.raises(ValueError, match="empty passphrase"):
        Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0", signing_key="")
    r = subprocess.run([sys.executable, "-m", "bee_sitl.cli", "sim", "--mavlink",
                        "tcpin:127.0.0.1:0", "--signing-key", ""],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and r.stderr == f"bee-sitl sim: error: {msg}\n"
