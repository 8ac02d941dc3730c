"""Fair, bounded links: no local client can starve the loop, lock the slots, or evict others.

Each case is one a review found: 8 idle TCP connections locked every later client out; 32 UDP
source ports pushed a ground station out; one flooding client made the loop handle all it sent
at once; a second sim could bind the same UDP port silently.
"""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Iterator

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as v20

from vehicle import Quadrotor
from vehicle.autopilot import Autopilot, endpoints

pytestmark = pytest.mark.timeout(60)
M = mavutil.mavlink


def port_of(ap: Autopilot) -> int:
    return int(ap.urls[0].rsplit(":", 1)[1])


@contextlib.contextmanager
def every_slot_taken(ap: Autopilot) -> Iterator[list[socket.socket]]:
    """MAX_PEERS TCP connections to the autopilot, closed afterwards whatever happens."""
    socks = [socket.create_connection(("127.0.0.1", port_of(ap)))
             for _ in range(endpoints.MAX_PEERS)]
    try:
        yield socks
    finally:
        for s in socks:
            s.close()


def packet(msg: v20.MAVLink_message, seq: int = 0) -> bytes:
    codec = v20.MAVLink(None, srcSystem=255, srcComponent=190)
    codec.seq = seq % 256
    return msg.pack(codec)


def test_idle_tcp_connections_cannot_hold_every_slot(ap, monkeypatch) -> None:
    """MAX_PEERS silent sockets, then a real client: it gets in by evicting a silent one."""
    monkeypatch.setattr(endpoints, "IDLE_EVICT_S", 0.3)
    with every_slot_taken(ap):
        ap.step(0.05)
        assert len(ap._links.peers) == endpoints.MAX_PEERS
        time.sleep(0.4)  # every idle one is now silent longer than IDLE_EVICT_S
        c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port_of(ap)}", source_system=250)
        try:
            hb = None
            for _ in range(40):
                ap.step(0.05)
                hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
                if hb is not None:
                    break
            assert hb is not None  # served, with MAX_PEERS peers still the most
            assert len(ap._links.peers) == endpoints.MAX_PEERS
        finally:
            c.close()


def test_a_talking_tcp_client_is_not_evicted(ap, monkeypatch) -> None:
    """The eviction takes the silent, never one that spoke within IDLE_EVICT_S."""
    monkeypatch.setattr(endpoints, "IDLE_EVICT_S", 0.3)
    with every_slot_taken(ap) as socks:
        ap.step(0.05)
        time.sleep(0.4)
        hb = packet(v20.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        for s in socks:
            s.sendall(hb)
        ap.step(0.05)  # all heard just now
        late = socket.create_connection(("127.0.0.1", port_of(ap)))
        try:
            ap.step(0.05)
            late.settimeout(0.5)
            assert late.recv(1) == b""  # refused: closed at once
        finally:
            late.close()


def test_udp_source_ports_cannot_push_a_ground_station_out() -> None:
    ap = Autopilot(Quadrotor(), url="udpin:127.0.0.1:0")
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attackers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(32)]
    try:
        port = port_of(ap)
        hb = packet(v20.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        gcs.sendto(hb, ("127.0.0.1", port))
        ap.step(0.05)
        for a in attackers:  # 32 new addresses, all at once
            a.sendto(hb, ("127.0.0.1", port))
        ap.step(0.05)
        names = [p.name for p in ap._links.peers]
        assert any(n.endswith(f":{gcs.getsockname()[1]}") for n in names)
        assert len(names) == endpoints.MAX_PEERS
    finally:
        for s in (gcs, *attackers):
            s.close()
        ap.close()


def test_a_flood_is_handled_at_most_one_budget_per_poll(ap) -> None:
    """10,000 PARAM_REQUEST_READs at once: one poll handles at most POLL_BYTES_PER_PEER of
    them (16384 // packet size), the rest wait in the kernel for later polls."""
    flood = socket.create_connection(("127.0.0.1", port_of(ap)))
    try:
        one = packet(v20.MAVLink_param_request_read_message(1, 1, b"ANGLE_MAX", -1))
        flood.sendall(b"".join(packet(v20.MAVLink_param_request_read_message(
            1, 1, b"ANGLE_MAX", -1), k) for k in range(10_000)))
        time.sleep(0.2)  # in the kernel's buffers
        first = ap.poll()
        assert 0 < first <= endpoints.POLL_BYTES_PER_PEER // len(one) + 1
        assert ap.poll() > 0  # the rest come in later polls, none lost to the budget
    finally:
        flood.close()


def test_two_sims_cannot_share_a_udp_port() -> None:
    first = Autopilot(Quadrotor(), url="udpin:127.0.0.1:0")
    try:
        with pytest.raises(OSError):
            Autopilot(Quadrotor(), url=f"udpin:127.0.0.1:{port_of(first)}")
    finally:
        first.close()


def test_a_tcp_client_silent_for_a_minute_is_closed(ap, monkeypatch) -> None:
    """IDLE_CLOSE_S (60 s; 0.3 s here): no HEARTBEAT means the client is gone."""
    monkeypatch.setattr(endpoints, "IDLE_CLOSE_S", 0.3)
    s = socket.create_connection(("127.0.0.1", port_of(ap)))
    try:
        ap.step(0.05)
        assert len(ap._links.peers) == 1
        time.sleep(0.4)
        ap.step(0.05)
        assert ap._links.peers == []
    finally:
        s.close()


def test_a_flood_of_small_messages_is_capped_per_poll(ap) -> None:
    """16 KiB of 12-byte-payload HEARTBEATs is over 700 messages: one poll takes 512."""
    flood = socket.create_connection(("127.0.0.1", port_of(ap)))
    try:
        hb = packet(v20.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        flood.sendall(hb * (endpoints.POLL_BYTES_PER_PEER // len(hb) + 100))
        time.sleep(0.2)
        assert ap.poll() == endpoints.POLL_MESSAGES_PER_PEER
        assert ap._links.peers[0].flooded > 0
    finally:
        flood.close()
