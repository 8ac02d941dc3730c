"""The sockets behind the autopilot's links: endpoints, and one :class:`Peer` per remote.

Connection strings are pymavlink's (``tcpin:127.0.0.1:5760``, ``udpin:127.0.0.1:14550``,
``udpout:127.0.0.1:14550``), but the sockets are our own, because pymavlink's server side
does not fit an autopilot:

* ``mavtcpin`` serves a single client and does not notice it leaving when reading
  (``recv`` returning ``b''`` is not treated as end of stream; only a later failed write
  frees the port), so a second ground station is never served and a reconnecting one waits;
* a ``mavfile`` switches the MAVLink version of the *whole process* (``set_dialect``, the
  ``MAVLINK20`` environment variable) on the first byte it receives, which would also flip
  the pymavlink clients that tests and scripts run in the same process.

So a TCP server accepts up to MAX_PEERS clients, a UDP endpoint tells its remotes apart by
address, and each peer gets the codec :mod:`vehicle.autopilot.link` makes for it. Nothing here
blocks: :meth:`Endpoint.poll` reads what the kernel already holds, and writes that the kernel
cannot take at once are queued per peer (and dropped, counted, beyond a limit, as ArduPilot
drops messages without transmit space).
"""

from __future__ import annotations

import errno
import logging
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"  # loopback unless the connection string names another address
MAX_PEERS = 8  # per endpoint
MAX_QUEUED_BYTES = 256 * 1024  # per TCP peer; beyond this new messages are dropped
# Fairness: what one peer may make the autopilot read and parse in one poll (one control
# period or less). A flood beyond it waits in the kernel (TCP: the sender is slowed by flow
# control) or is dropped there (UDP), so one client can neither starve the loop nor the others.
POLL_BYTES_PER_PEER = 16 * 1024
POLL_MESSAGES_PER_PEER = 512  # and at most this many messages of it (more are dropped, counted)
IDLE_EVICT_S = 5.0  # a full TCP server lets a new client in by closing one silent this long
IDLE_CLOSE_S = 60.0  # a TCP client silent this long is closed in any case (no HEARTBEAT = gone)
UDP_AGE_S = 10.0  # a udpin peer silent this long gives its slot to a new address
_RECV_BYTES = 4096
_MAX_READS = 256  # datagrams per UDP socket per poll (all peers together)


@dataclass(frozen=True, slots=True)
class Address:
    """A parsed connection string."""

    scheme: str  # "tcpin", "udpin" or "udpout"
    host: str
    port: int

    @classmethod
    def parse(cls, url: str) -> Address:
        """``scheme:host:port`` or ``scheme:port`` (host then 127.0.0.1), pymavlink's syntax."""
        scheme, _, rest = url.partition(":")
        if scheme not in ("tcpin", "udpin", "udpout") or not rest:
            raise ValueError(f"unsupported MAVLink connection {url!r}: use tcpin:HOST:PORT, "
                             "udpin:HOST:PORT or udpout:HOST:PORT")
        host, _, port = rest.rpartition(":")
        try:
            number = int(port)
        except ValueError:
            raise ValueError(f"bad port in MAVLink connection {url!r}") from None
        if not 0 <= number <= 65535 or (scheme == "udpout" and number == 0):
            raise ValueError(f"bad port in MAVLink connection {url!r}")
        return cls(scheme, host or DEFAULT_HOST, number)

    def __str__(self) -> str:
        return f"{self.scheme}:{self.host}:{self.port}"


class Peer:
    """One remote MAVLink system: its codec (parser + sender) and what the autopilot keeps per link.

    ``data`` is free for the autopilot's per-link state (telemetry schedule, ...).
    """

    def __init__(self, name: str, send: Callable[[bytes], bool], codec: mavlink.MAVLink) -> None:
        self.name = name
        self._send = send
        self.mav = codec
        self.mav.file = self  # pymavlink's MAVLink.send() calls file.write(buf)
        self.alive = True
        self.dropped = 0  # messages not sent for lack of buffer space
        self.rejected = 0  # packets refused by signing
        self.flooded = 0  # messages beyond POLL_MESSAGES_PER_PEER in one poll, dropped
        self.data: dict[str, object] = {}

    def write(self, buf: bytes) -> None:
        """Hand one packed packet to the socket (pymavlink's file interface)."""
        if self.alive and not self._send(buf):
            self.dropped += 1

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Pack ``msg`` with this peer's sequence number and signature and send it."""
        if self.alive:
            self.mav.send(msg)

    def __repr__(self) -> str:
        return f"Peer({self.name})"


class Endpoint:
    """A bound or connected socket and the peers reached through it."""

    def __init__(self, address: Address, make_codec: Callable[[], mavlink.MAVLink]) -> None:
        self.address = address
        self._make_codec = make_codec
        self.peers: list[Peer] = []
        self.url = str(address)

    def sockets(self) -> list[socket.socket]:
        raise NotImplementedError

    def poll(self, on_peer: Callable[[Peer], None]) -> list[tuple[Peer, list]]:
        raise NotImplementedError

    def flush(self) -> None:
        """Push queued bytes (TCP only)."""

    def close(self) -> None:
        raise NotImplementedError


class _TcpConnection:
    """One accepted TCP client: non-blocking socket plus an output queue."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.out = bytearray()
        self.dead = False
        self.heard = time.monotonic()  # when it last sent anything

    def send(self, buf: bytes) -> bool:
        if self.dead:
            return False
        if len(self.out) + len(buf) > MAX_QUEUED_BYTES:
            return False
        self.out += buf
        self.flush()
        return True

    def flush(self) -> None:
        while self.out and not self.dead:
            try:
                n = self.sock.send(self.out)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.dead = True
                return
            del self.out[:n]


class TcpServer(Endpoint):
    """``tcpin``: listen, accept up to MAX_PEERS clients, each its own peer."""

    def __init__(self, address: Address, make_codec: Callable[[], mavlink.MAVLink]) -> None:
        super().__init__(address, make_codec)
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.listener.bind((address.host, address.port))
            self.listener.listen(MAX_PEERS)
        except OSError:
            self.listener.close()
            raise
        self.listener.setblocking(False)
        host, port = self.listener.getsockname()[:2]
        self.url = f"tcpin:{host}:{port}"
        self._conns: dict[Peer, _TcpConnection] = {}

    def sockets(self) -> list[socket.socket]:
        return [self.listener, *(c.sock for c in self._conns.values())]

    def poll(self, on_peer: Callable[[Peer], None]) -> list[tuple[Peer, list]]:
        for _ in range(MAX_PEERS + 1):
            try:
                sock, remote = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if len(self._conns) >= MAX_PEERS and not self._evict_idle():
                log.warning("%s: refusing %s:%d, already %d clients", self.url, *remote[:2],
                            MAX_PEERS)
                sock.close()
                continue
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn = _TcpConnection(sock)
            peer = Peer(f"{self.url}<-{remote[0]}:{remote[1]}", conn.send, self._make_codec())
            self._conns[peer] = conn
            self.peers.append(peer)
            log.info("%s: client %s:%d connected", self.url, *remote[:2])
            on_peer(peer)
        received = []
        for peer, conn in list(self._conns.items()):
            msgs: list = []
            budget = POLL_BYTES_PER_PEER
            while budget > 0:
                try:
                    data = conn.sock.recv(min(_RECV_BYTES, budget))
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    conn.dead = True
                    break
                if not data:  # orderly shutdown by the client
                    conn.dead = True
                    break
                budget -= len(data)
                conn.heard = time.monotonic()
                msgs.extend(peer.mav.parse_buffer(data) or ())
            if msgs:
                received.append((peer, _capped(peer, msgs)))
            if not conn.dead and time.monotonic() - conn.heard > IDLE_CLOSE_S:
                log.warning("%s: closing %s, silent for %.0f s", self.url, peer.name,
                            time.monotonic() - conn.heard)
                conn.dead = True
            if conn.dead:
                self._drop(peer)
        return received

    def _evict_idle(self) -> bool:
        """Close the longest-silent client if it has been silent IDLE_EVICT_S: connections that
        never speak must not hold every slot for ever."""
        peer, conn = min(self._conns.items(), key=lambda pc: pc[1].heard)
        if time.monotonic() - conn.heard < IDLE_EVICT_S:
            return False
        log.warning("%s: closing %s, silent for %.0f s, to let a new client in", self.url,
                    peer.name, time.monotonic() - conn.heard)
        self._drop(peer)
        return True

    def _drop(self, peer: Peer) -> None:
        conn = self._conns.pop(peer)
        conn.sock.close()
        peer.alive = False
        self.peers.remove(peer)
        log.info("%s: %s disconnected", self.url, peer.name)

    def flush(self) -> None:
        for peer, conn in list(self._conns.items()):
            conn.flush()
            if conn.dead:
                self._drop(peer)

    def close(self) -> None:
        for peer in list(self._conns):
            self._drop(peer)
        self.listener.close()


class Udp(Endpoint):
    """``udpin`` (peers are the addresses that wrote to us) and ``udpout`` (one fixed peer)."""

    def __init__(self, address: Address, make_codec: Callable[[], mavlink.MAVLink]) -> None:
        super().__init__(address, make_codec)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if address.scheme == "udpin":  # no SO_REUSEADDR: on Linux it lets two sims share
                self.sock.bind((address.host, address.port))  # a UDP port, silently
            elif socket.gethostbyname(address.host).startswith("127."):
                # replies come back to this socket: keep it off the network for a local peer
                self.sock.bind((DEFAULT_HOST, 0))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self._by_addr: dict[tuple[str, int], Peer] = {}
        self._last_heard: dict[Peer, float] = {}
        if address.scheme == "udpin":
            host, port = self.sock.getsockname()[:2]
            self.url = f"udpin:{host}:{port}"
        else:
            self._fixed = self._add((socket.gethostbyname(address.host), address.port))

    def _add(self, addr: tuple[str, int]) -> Peer:
        def send(buf: bytes, addr: tuple[str, int] = addr) -> bool:
            try:
                self.sock.sendto(buf, addr)
            except OSError:  # no listener yet, buffer full, ...: a datagram is lost, as on air
                return False
            return True

        peer = Peer(f"{self.url}<->{addr[0]}:{addr[1]}", send, self._make_codec())
        self._by_addr[addr] = peer
        self.peers.append(peer)
        self._last_heard[peer] = time.monotonic()
        return peer

    def sockets(self) -> list[socket.socket]:
        return [self.sock]

    def poll(self, on_peer: Callable[[Peer], None]) -> list[tuple[Peer, list]]:
        received: dict[Peer, list] = {}
        spent: dict[Peer, int] = {}
        for _ in range(_MAX_READS):
            try:
                data, addr = self.sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # e.g. ECONNREFUSED reported for an earlier udpout datagram
                if e.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                break
            addr = addr[:2]
            if self.address.scheme == "udpout":
                peer = self._fixed
            else:
                peer = self._by_addr.get(addr)
                if peer is None:
                    if len(self.peers) >= MAX_PEERS:  # a slot only from a peer gone silent
                        oldest = min(self.peers, key=self._last_heard.__getitem__)
                        if time.monotonic() - self._last_heard[oldest] < UDP_AGE_S:
                            continue  # full of live peers: new source ports cannot evict them
                        self._forget(oldest)
                    peer = self._add(addr)
                    log.info("%s: client %s:%d", self.url, *addr)
                    on_peer(peer)
            self._last_heard[peer] = time.monotonic()
            spent[peer] = spent.get(peer, 0) + len(data)
            if spent[peer] > POLL_BYTES_PER_PEER:
                continue  # over its share this poll: dropped, as a full radio link would
            msgs = peer.mav.parse_buffer(data)
            if msgs:
                received.setdefault(peer, []).extend(msgs)
        return [(peer, _capped(peer, msgs)) for peer, msgs in received.items()]

    def _forget(self, peer: Peer) -> None:
        self.peers.remove(peer)
        del self._last_heard[peer]
        self._by_addr = {a: p for a, p in self._by_addr.items() if p is not peer}
        peer.alive = False

    def close(self) -> None:
        for peer in list(self.peers):
            self._forget(peer)
        self.sock.close()


def _capped(peer: Peer, msgs: list) -> list:
    """A peer's messages of one poll, at most POLL_MESSAGES_PER_PEER (the rest counted)."""
    if len(msgs) > POLL_MESSAGES_PER_PEER:
        peer.flooded += len(msgs) - POLL_MESSAGES_PER_PEER
        del msgs[POLL_MESSAGES_PER_PEER:]
    return msgs


def open_endpoint(address: Address, make_codec: Callable[[], mavlink.MAVLink]) -> Endpoint:
    """Bind (or, for udpout, aim) the socket ``address`` names; OSError if it cannot."""
    return (TcpServer if address.scheme == "tcpin" else Udp)(address, make_codec)
