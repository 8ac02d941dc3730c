"""MAVLink byte transport for the simulated autopilot: endpoints, peers, one codec per peer.

Connection strings are pymavlink's (``tcpin:127.0.0.1:5760``, ``udpin:127.0.0.1:14550``,
``udpout:127.0.0.1:14550``), but the sockets are our own, because pymavlink's server side
does not fit an autopilot:

* ``mavtcpin`` serves a single client and does not notice it leaving when reading
  (``recv`` returning ``b''`` is not treated as end of stream; only a later failed write
  frees the port), so a second ground station is never served and a reconnecting one waits;
* a ``mavfile`` switches the MAVLink version of the *whole process* (``set_dialect``, the
  ``MAVLINK20`` environment variable) on the first byte it receives, which would also flip
  the pymavlink clients that tests and scripts run in the same process.

So each peer (a TCP connection, or a UDP remote address) gets its own
``pymavlink.dialects.v20.ardupilotmega.MAVLink`` codec, as each ArduPilot channel has its own
parser, sequence number and signing state. Nothing here blocks: :meth:`Links.poll` reads what
the kernel already holds, and writes that the kernel cannot take at once are queued per peer
(and dropped, counted, beyond a limit, as ArduPilot drops messages without transmit space).

Signing (MAVLink 2): with a key, every peer signs what it sends, and the parser refuses any
unsigned or wrongly signed packet except RADIO_STATUS and RADIO, ArduPilot's own accept list.
The replay-protection timestamps are shared by all peers, as ArduPilot shares its signing
streams across channels, so a packet captured on one link cannot be replayed on another.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import logging
import select
import socket
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"  # loopback unless the connection string names another address
MAX_PEERS = 8  # per endpoint; a ninth TCP client is accepted and closed at once
MAX_QUEUED_BYTES = 256 * 1024  # per TCP peer; beyond this new messages are dropped
_RECV_BYTES = 65536
_MAX_READS = 256  # per socket per poll: bounds the work a flooding peer can cause
_SIGNING_EPOCH = 1420070400  # MAVLink signing timestamps count from 2015-01-01 UTC
_UNSIGNED_OK = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})


def signing_key(key: bytes | str) -> bytes:
    """The 32-byte MAVLink 2 secret key: ``bytes`` as given, a passphrase hashed with SHA-256.

    SHA-256 of the passphrase is what MAVProxy's ``signing setup <passphrase>`` uses, so the
    same passphrase works on both ends.
    """
    if isinstance(key, str):
        if not key:
            raise ValueError("signing passphrase must not be empty")
        return hashlib.sha256(key.encode("utf-8")).digest()
    key = bytes(key)
    if len(key) != 32:
        raise ValueError(f"a MAVLink 2 signing key is 32 bytes, got {len(key)}")
    return key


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


class _Endpoint:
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


class _TcpServer(_Endpoint):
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
            if len(self._conns) >= MAX_PEERS:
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
            for _ in range(_MAX_READS):
                try:
                    data = conn.sock.recv(_RECV_BYTES)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    conn.dead = True
                    break
                if not data:  # orderly shutdown by the client
                    conn.dead = True
                    break
                msgs.extend(peer.mav.parse_buffer(data) or ())
            if msgs:
                received.append((peer, msgs))
            if conn.dead:
                self._drop(peer)
        return received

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


class _Udp(_Endpoint):
    """``udpin`` (peers are the addresses that wrote to us) and ``udpout`` (one fixed peer)."""

    def __init__(self, address: Address, make_codec: Callable[[], mavlink.MAVLink]) -> None:
        super().__init__(address, make_codec)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if address.scheme == "udpin":
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.sock.bind((address.host, address.port))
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
                    if len(self.peers) >= MAX_PEERS:  # forget the longest-silent one
                        oldest = min(self.peers, key=self._last_heard.__getitem__)
                        self._forget(oldest)
                    peer = self._add(addr)
                    log.info("%s: client %s:%d", self.url, *addr)
                    on_peer(peer)
            self._last_heard[peer] = time.monotonic()
            msgs = peer.mav.parse_buffer(data)
            if msgs:
                received.setdefault(peer, []).extend(msgs)
        return list(received.items())

    def _forget(self, peer: Peer) -> None:
        self.peers.remove(peer)
        del self._last_heard[peer]
        self._by_addr = {a: p for a, p in self._by_addr.items() if p is not peer}
        peer.alive = False

    def close(self) -> None:
        for peer in list(self.peers):
            self._forget(peer)
        self.sock.close()


class Links:
    """All endpoints of one autopilot: open them, poll them, send to their peers, close them."""

    def __init__(self, urls: str | Iterable[str], system_id: int, component_id: int,
                 key: bytes | str | None = None,
                 on_peer: Callable[[Peer], None] | None = None) -> None:
        """Open every endpoint in ``urls`` (one string or several); raise if any cannot bind."""
        urls = [urls] if isinstance(urls, str) else list(urls)
        if not urls:
            raise ValueError("need at least one MAVLink connection string")
        addresses = [Address.parse(u) for u in urls]
        self.system_id = system_id
        self.component_id = component_id
        self.key = None if key is None else signing_key(key)
        self._on_peer = on_peer or (lambda peer: None)
        self._streams: dict = {}  # signing replay timestamps, shared by all peers
        self._next_link_id = 0
        self.rejected = 0  # packets refused by signing, all peers, since the start
        self.endpoints: list[_Endpoint] = []
        try:
            for a in addresses:
                cls = _TcpServer if a.scheme == "tcpin" else _Udp
                self.endpoints.append(cls(a, self._codec))
        except OSError as e:
            self.close()
            raise OSError(e.errno, f"cannot open MAVLink endpoint {a}: {e.strerror}") from None
        for ep in self.endpoints:  # udpout peers exist from the start
            for peer in ep.peers:
                self._on_peer(peer)

    @property
    def urls(self) -> list[str]:
        """The endpoints as bound (a requested port 0 shows the port the system chose)."""
        return [ep.url for ep in self.endpoints]

    @property
    def peers(self) -> list[Peer]:
        """Every peer currently connected, over all endpoints."""
        return [p for ep in self.endpoints for p in ep.peers]

    def _codec(self) -> mavlink.MAVLink:
        mav = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        mav.robust_parsing = True  # bad bytes become BAD_DATA messages, never exceptions
        if self.key is not None:
            s = mav.signing
            s.secret_key = self.key
            s.sign_outgoing = True
            s.link_id = self._next_link_id
            self._next_link_id = (self._next_link_id + 1) % 256
            s.timestamp = int((max(time.time(), _SIGNING_EPOCH) - _SIGNING_EPOCH) * 100_000)
            s.allow_unsigned_callback = lambda mav, msg_id: msg_id in _UNSIGNED_OK
            s.stream_timestamps = self._streams
        return mav

    def poll(self) -> list[tuple[Peer, mavlink.MAVLink_message]]:
        """Everything received since the last call, in arrival order per peer; never blocks.

        Malformed packets are dropped here; packets refused by signing are counted on the peer.
        """
        out = []
        for ep in self.endpoints:
            for peer, msgs in ep.poll(self._on_peer):
                for m in msgs:
                    if m.get_type() == "BAD_DATA":
                        if getattr(m, "reason", "") == "Invalid signature":
                            peer.rejected += 1
                            self.rejected += 1
                        continue
                    out.append((peer, m))
        return out

    def broadcast(self, msg: mavlink.MAVLink_message) -> None:
        """Send ``msg`` to every peer."""
        for peer in self.peers:
            peer.send(msg)

    def flush(self) -> None:
        """Retry queued TCP output and reap peers whose connection failed."""
        for ep in self.endpoints:
            ep.flush()

    def wait(self, timeout: float) -> bool:
        """Block up to ``timeout`` s until some socket has input; True if one has."""
        socks = [s for ep in self.endpoints for s in ep.sockets()]
        if not socks:
            time.sleep(max(timeout, 0.0))
            return False
        try:
            readable, _, _ = select.select(socks, [], [], max(timeout, 0.0))
        except (OSError, ValueError):  # a socket closed under us by another thread
            return False
        return bool(readable)

    def close(self) -> None:
        """Close every socket; safe to call twice."""
        for ep in self.endpoints:
            with contextlib.suppress(OSError):
                ep.close()
        self.endpoints = []
