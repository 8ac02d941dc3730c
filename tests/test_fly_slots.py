"""fly's link waits for a free client slot: an autopilot whose TCP slots are all taken closes a
new connection at once (vehicle/autopilot/endpoints.py: MAX_PEERS, then close after accept);
fly tried once and exited "the autopilot closed the link", though a slot freed 0.5 s later.
Now it tries again for --link-timeout seconds, saying so once."""

from __future__ import annotations

import threading
import time

import pytest
from pymavlink import mavutil

from bee_sitl.flight.client import EXIT_CONNECT, FlyError, Link
from vehicle.autopilot.endpoints import MAX_PEERS

pytestmark = pytest.mark.timeout(60)


class Clients:
    """MAX_PEERS ground stations holding every slot, each heard once a second (so none is the
    idle one a full server would close for a newcomer)."""

    def __init__(self, port: int) -> None:
        self.conns = []
        for i in range(MAX_PEERS):
            c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=200 + i)
            assert c.wait_heartbeat(timeout=10)
            self.conns.append(c)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.beat, daemon=True)
        self.thread.start()

    def beat(self) -> None:
        while not self.stop.wait(0.2):
            for c in list(self.conns):
                try:
                    c.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                         mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                    while c.recv_match(blocking=False) is not None:
                        pass
                except (OSError, ConnectionError):
                    pass

    def free_one(self) -> None:
        self.conns.pop().close()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        for c in self.conns:
            c.close()


def test_fly_connects_when_a_slot_frees_half_a_second_later(realtime_ap, capsys) -> None:
    url = realtime_ap.urls[0].replace("tcpin:", "tcp:")
    clients = Clients(int(url.rsplit(":", 1)[1]))
    try:
        freed = threading.Timer(0.5, clients.free_one)
        start = time.monotonic()
        freed.start()
        link = Link(url, timeout=10.0, retry_closed=5.0)
        took = time.monotonic() - start
        freed.join()
        try:
            link.pump()
            assert link.closed is None and link.alive(5.0)
        finally:
            link.close()
    finally:
        clients.close()
    err = capsys.readouterr().err
    assert 0.5 <= took < 3.0
    assert err.count("closed the connection before its first heartbeat") == 1
    assert "fly: the autopilot closed the link" not in err


def test_slots_that_never_free_end_in_one_line_after_the_link_timeout(realtime_ap,
                                                                      capsys) -> None:
    url = realtime_ap.urls[0].replace("tcpin:", "tcp:")
    clients = Clients(int(url.rsplit(":", 1)[1]))
    try:
        start = time.monotonic()
        with pytest.raises(FlyError, match="closed every connection before its first "
                                           r"heartbeat for 1 s; are all its client slots") as e:
            Link(url, timeout=10.0, retry_closed=1.0)
        took = time.monotonic() - start
    finally:
        clients.close()
    assert e.value.code == EXIT_CONNECT and 0.8 <= took < 2.0
    assert capsys.readouterr().err.count("retrying for up to 1 s") == 1
