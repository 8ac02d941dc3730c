"""The autopilot's MAVLink links: one MAVLink 2 codec per peer, signing, every endpoint.

Each peer (a TCP connection, or a UDP remote address; :mod:`vehicle.autopilot.endpoints`
owns the sockets) gets its own ``pymavlink.dialects.v20.ardupilotmega.MAVLink`` codec, as each
ArduPilot channel has its own parser, sequence number and signing state.

Signing (MAVLink 2): with a key, every peer signs what it sends, and the parser refuses any
unsigned or wrongly signed packet except RADIO_STATUS and RADIO, ArduPilot's own accept list.
pymavlink's own ``check_signature`` stores a stream's timestamp *before* it checks the
signature, so anyone could poison it without the key; :class:`SignatureCheck` replaces it on
every codec (ours and the onboard client's): signature first, then the timestamp rule, in a
bounded table kept per connection. :func:`signing_key` is the one place a key is derived.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import select
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.autopilot.endpoints import Address, Endpoint, Peer, open_endpoint

DEFAULT_URL = "tcpin:127.0.0.1:5760"  # where the autopilot listens: ArduPilot SITL's first port
DEFAULT_CLIENT_URL = DEFAULT_URL.replace("tcpin:", "tcp:", 1)  # what a client connects to
_SIGNING_EPOCH = 1420070400  # MAVLink signing timestamps count from 2015-01-01 UTC
_UNSIGNED_OK = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})
MAX_STREAMS = 64  # signing streams remembered per connection; the oldest is forgotten beyond
NEW_STREAM_WINDOW = 60 * 100_000  # a new stream may be up to one minute (10 us units) behind
_SIG_BLOCK = 13  # link id (1) + timestamp (6) + signature (6)
_EMPTY_KEY = ("--signing-key '': an empty passphrase would turn signing off; give a "
              "passphrase or leave the option out")


def signing_key(key: bytes | str | None) -> bytes:
    """The 32-byte MAVLink 2 secret key: ``bytes`` as given, a passphrase hashed with SHA-256.

    SHA-256 of the passphrase is what MAVProxy's ``signing setup <passphrase>`` uses, so the
    same passphrase works on both ends. An empty passphrase is refused rather than read as
    "no signing", which would silently leave the link open.
    """
    if key is None or isinstance(key, str):
        if not key:
            raise ValueError(_EMPTY_KEY)
        return hashlib.sha256(key.encode("utf-8")).digest()
    key = bytes(key)
    if len(key) != 32:
        raise ValueError(f"a MAVLink 2 signing key is 32 bytes, got {len(key)}")
    return key


def signing_now() -> int:
    """The wall clock as a MAVLink signing timestamp: 10 us units since 2015-01-01 UTC."""
    return int((max(time.time(), _SIGNING_EPOCH) - _SIGNING_EPOCH) * 100_000)


class SignatureCheck:
    """One connection's incoming-signature check, replacing pymavlink's ``check_signature``.

    Why our own: pymavlink stores the timestamp before it verifies the signature, so a forged
    packet with timestamp 2**48 makes every later genuine packet of that stream "old", and
    every forged stream id grows its table. Here the signature (first 6 bytes of
    SHA-256(key + header + payload + CRC + link id + timestamp)) is verified first, so a
    packet without the key changes nothing; then the spec's rule: a known stream
    ``(link id, system, component)`` must move strictly forward, a new one may be at most a
    minute behind the connection's current time, max(wall clock, this connection's signing
    timestamp), which is never below a timestamp accepted here. At most ``max_streams`` are
    kept; the least recently accepted one is forgotten (the spec allows a limited table).
    """

    def __init__(self, mav: mavlink.MAVLink, max_streams: int = MAX_STREAMS) -> None:
        """Check ``mav``'s incoming packets from now on, with its ``signing.secret_key``."""
        if mav.signing.secret_key is None:
            raise ValueError("SignatureCheck needs a codec with a signing key")
        self.mav = mav
        self.max_streams = max_streams
        self.streams: OrderedDict[tuple[int, int, int], int] = OrderedDict()
        mav.signing.stream_timestamps = self.streams  # where pymavlink tools look for them
        mav.check_signature = self  # decode() calls self.check_signature(msgbuf, sys, comp)

    def __call__(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """True if the packet is signed with our key and its timestamp is acceptable."""
        signing = self.mav.signing
        if signing.secret_key is None or len(msgbuf) < 10 + 2 + _SIG_BLOCK:
            return False
        digest = hashlib.sha256(bytes(signing.secret_key) + bytes(msgbuf[:-6])).digest()
        if not hmac.compare_digest(digest[:6], bytes(msgbuf[-6:])):
            return False  # nothing is stored for a packet that does not carry the key
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (msgbuf[-_SIG_BLOCK], src_system, src_component)
        last = self.streams.get(stream)
        if last is None:
            if timestamp + NEW_STREAM_WINDOW < max(signing_now(), signing.timestamp):
                return False
        elif timestamp <= last:
            return False  # a replay, or out of order
        self.streams[stream] = timestamp
        self.streams.move_to_end(stream)
        while len(self.streams) > self.max_streams:
            self.streams.popitem(last=False)
        signing.timestamp = max(signing.timestamp, timestamp)  # as pymavlink and ArduPilot do
        return True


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
        self._next_link_id = 0
        self.rejected = 0  # packets refused by signing, all peers, since the start
        self.endpoints: list[Endpoint] = []
        try:
            for a in addresses:
                self.endpoints.append(open_endpoint(a, self._codec))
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
            s.timestamp = signing_now()
            s.allow_unsigned_callback = lambda mav, msg_id: msg_id in _UNSIGNED_OK
            SignatureCheck(mav)  # one table per codec, so per connection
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
