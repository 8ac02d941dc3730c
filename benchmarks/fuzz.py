"""MAVLink fuzzing and floods against a running sim: does the vehicle stay alive and on time?

Run: python benchmarks/fuzz.py [--seconds 10] [--seed 1] [--attacks all|name,name]
(tests/test_fuzz.py runs the same attacks for 2 s each in CI.)

A `bee-sitl sim --speedup 1` process is the target (real sockets, its own process, so the
attacker's work does not share its interpreter). A well-behaved monitor client stays connected
throughout, as a ground station would, and measures what a user would notice:
- the sim's rate: simulated seconds per wall second, from ATTITUDE's time_boot_ms (1.0 = held);
- the longest wall-clock gap between two HEARTBEATs it received (1 s is normal);
- STATUSTEXTs it was sent (another client's flood must not spill over to it);
- whether its own commands are still answered (a COMMAND_ACK at the end of every attack);
- the sim's resident memory before and after (VmRSS).
Attacks: random bytes; every message type of the dialect with random fields; floods of
HEARTBEAT, PARAM_REQUEST_LIST, unknown-name PARAM_SET and invalid setpoints; forged signed
packets (the sim and the monitor share a key, the attacker does not); connect/disconnect
cycles and connections that never speak (slot exhaustion).
"""

from __future__ import annotations

import argparse
import itertools
import os
import random
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as v20

from bee_sitl.flight.launch import free_port

PY = [sys.executable, "-m", "bee_sitl.cli"]
KEY = "fuzz-passphrase"


def frame(msg_id: int, payload: bytes, seq: int, sysid: int = 200, compid: int = 1) -> bytes:
    """A MAVLink 2 frame with a correct CRC around ``payload`` (which may be anything)."""
    cls = v20.mavlink_map[msg_id]
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, sysid, compid,
                         msg_id & 0xFFFF, msg_id >> 16)
    crc = mavutil.x25crc(header[1:] + payload)
    crc.accumulate(bytes([cls.crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def packed(msg: v20.MAVLink_message, seq: int = 0, sysid: int = 200) -> bytes:
    codec = v20.MAVLink(None, srcSystem=sysid, srcComponent=1)
    codec.seq = seq & 0xFF
    return msg.pack(codec)


# --- attacks: each yields packets (bytes) to send as fast as the socket takes them -----------
def random_bytes(rng: random.Random) -> Callable[[int], bytes]:
    return lambda k: rng.randbytes(4096)


def random_messages(rng: random.Random) -> Callable[[int], bytes]:
    ids = sorted(v20.mavlink_map)

    def make(k: int) -> bytes:
        msg_id = ids[k % len(ids)]
        size = v20.mavlink_map[msg_id].unpacker.size
        return frame(msg_id, rng.randbytes(size), k, sysid=rng.choice((1, 200, 255)))
    return make


def heartbeats(rng: random.Random) -> Callable[[int], bytes]:
    hb = v20.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    return lambda k: packed(hb, k)


def param_lists(rng: random.Random) -> Callable[[int], bytes]:
    return lambda k: packed(v20.MAVLink_param_request_list_message(1, 1), k)


def unknown_param_sets(rng: random.Random) -> Callable[[int], bytes]:
    return lambda k: packed(v20.MAVLink_param_set_message(
        1, 1, f"NOPE_{k % 9999}".encode(), 1.0, 9), k)


def bad_setpoints(rng: random.Random) -> Callable[[int], bytes]:
    nan, inf = float("nan"), float("inf")

    def make(k: int) -> bytes:
        v = [rng.choice((nan, inf, -inf, 1e30, rng.uniform(-50, 50))) for _ in range(11)]
        return packed(v20.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, rng.choice((1, 7, 8, 9)), rng.randrange(65536), *v), k)
    return make


def forged_signed(rng: random.Random) -> Callable[[int], bytes]:
    """Signed-looking packets for the monitor's own stream with a far-future timestamp and a
    garbage signature; before the signing fix these poisoned the stream's timestamp."""
    def make(k: int) -> bytes:
        body = packed(v20.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), k, sysid=255)
        body = bytes([body[0], body[1], body[2] | 0x01]) + body[3:]  # incompat: signed
        link_id = k % 256
        return body + bytes([link_id]) + (2 ** 48 - 1).to_bytes(6, "little") + rng.randbytes(6)
    return make


def slots(rng: random.Random) -> Callable[[int], bytes]:
    return lambda k: b""  # run_attack opens and drops connections instead of sending


ATTACKS: dict[str, Callable[[random.Random], Callable[[int], bytes]]] = {
    "random_bytes": random_bytes, "random_messages": random_messages,
    "heartbeats": heartbeats, "param_lists": param_lists,
    "unknown_param_sets": unknown_param_sets, "bad_setpoints": bad_setpoints,
    "forged_signed": forged_signed, "slots": slots,
}


@dataclass
class Figures:
    attack: str
    sent_packets: int
    sent_mb: float
    sim_rate: float  # sim s per wall s during the attack (1.0 at --speedup 1)
    max_heartbeat_gap_s: float
    texts_to_monitor: int
    monitor_answered: bool
    rss_before_mb: float
    rss_after_mb: float


class Monitor:
    """The well-behaved client: records heartbeats (wall time) and ATTITUDE (sim time)."""

    def __init__(self, port: int, signed: bool) -> None:
        end = time.monotonic() + 60
        while True:  # the sim's imports take a few seconds; pymavlink would print each retry
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if time.monotonic() > end:
                    raise RuntimeError("the sim never listened") from None
                time.sleep(0.2)
        self.c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255,
                                            source_component=190)
        if self.c.wait_heartbeat(timeout=30) is None:
            raise RuntimeError("the sim never sent a heartbeat")
        if signed:
            from vehicle.autopilot.link import signing_key

            self.c.setup_signing(signing_key(KEY), sign_outgoing=True)
        self.c.mav.request_data_stream_send(1, 0, v20.MAV_DATA_STREAM_EXTRA1, 10, 1)
        self.beats: list[float] = []
        self.attitude: list[tuple[float, float]] = []  # (wall, sim)
        self.texts = 0
        self.acks = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        beat = 0.0
        while not self.stop.is_set():
            if time.monotonic() - beat > 1.0:  # a ground station's own 1 Hz HEARTBEAT
                beat = time.monotonic()
                self.c.mav.heartbeat_send(v20.MAV_TYPE_GCS, v20.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            m = self.c.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            kind, now = m.get_type(), time.monotonic()
            if kind == "HEARTBEAT":
                self.beats.append(now)
            elif kind == "ATTITUDE":
                self.attitude.append((now, m.time_boot_ms / 1000.0))
            elif kind == "STATUSTEXT":
                self.texts += 1
            elif kind == "COMMAND_ACK":
                self.acks += 1

    def ask(self, timeout: float = 5.0) -> bool:
        """A command of its own (REQUEST_MESSAGE AUTOPILOT_VERSION): answered in time?"""
        before = self.acks
        self.c.mav.command_long_send(1, 1, v20.MAV_CMD_REQUEST_MESSAGE, 0,
                                     v20.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.acks > before:
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.c.close()


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def start_sim(signed: bool) -> tuple[subprocess.Popen, int]:
    port = free_port()
    args = [*PY, "sim", "--tunnel", "empty", "--mavlink", f"tcpin:127.0.0.1:{port}",
            "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--speedup", "1", "--quiet",
            "--vehicle", f"fuzz{port}"]
    if signed:
        args += ["--signing-key", KEY]
    return subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE), port


def run_attack(name: str, seconds: float, seed: int) -> Figures:
    """One attack against a fresh sim; the figures the module docstring lists."""
    signed = name == "forged_signed"
    sim, port = start_sim(signed)
    monitor = attacker = None
    try:
        monitor = Monitor(port, signed)
        time.sleep(1.5)  # streams running, a baseline
        rss0 = rss_mb(sim.pid)
        make = ATTACKS[name](random.Random(seed))
        attacker = socket.create_connection(("127.0.0.1", port))
        attacker.settimeout(0.2)
        texts0, n, sent = monitor.texts, 0, 0
        t0 = time.monotonic()
        monitor.beats.clear()
        monitor.attitude.clear()
        idle: list[socket.socket] = []
        while name == "slots" and time.monotonic() - t0 < seconds:
            # connections that never speak, and connect/disconnect cycles: the slots must
            # neither fill for ever nor push the monitor (which speaks) out
            idle.append(socket.create_connection(("127.0.0.1", port)))
            if len(idle) > 12:
                idle.pop(0).close()
            n += 1
            time.sleep(0.01)
        for s in idle:
            s.close()
        while name != "slots" and time.monotonic() - t0 < seconds:
            data = b"".join(make(n + i) for i in range(64))
            try:
                attacker.sendall(data)
            except (TimeoutError, BlockingIOError):
                continue  # the sim reads at its own budget: we are being throttled
            except OSError:  # closed on us: reconnect, as a hostile client would
                attacker.close()
                attacker = socket.create_connection(("127.0.0.1", port))
                attacker.settimeout(0.2)
                continue
            n += 64
            sent += len(data)
        t1 = time.monotonic()
        answered = monitor.ask()
        beats = [t0, *[b for b in monitor.beats if t0 <= b <= t1], t1]
        att = [a for a in monitor.attitude if t0 <= a[0] <= t1]
        rate = ((att[-1][1] - att[0][1]) / (att[-1][0] - att[0][0])
                if len(att) > 1 and att[-1][0] > att[0][0] else 0.0)
        return Figures(name, n, sent / 1e6, rate, max(b - a for a, b in itertools.pairwise(beats)),
                       monitor.texts - texts0, answered, rss0, rss_mb(sim.pid))
    finally:
        if attacker is not None:
            attacker.close()
        if monitor is not None:
            monitor.close()
        sim.terminate()
        try:
            sim.wait(10)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="per attack (default 10)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--attacks", default="all", help="comma-separated names, or all")
    args = ap.parse_args()
    names = list(ATTACKS) if args.attacks == "all" else args.attacks.split(",")
    print(f"{'attack':<20}{'packets':>10}{'MB':>8}{'sim rate':>10}{'max hb gap':>12}"
          f"{'texts':>7}{'answered':>10}{'RSS MB':>16}")
    for name in names:
        f = run_attack(name, args.seconds, args.seed)
        print(f"{f.attack:<20}{f.sent_packets:>10}{f.sent_mb:>8.1f}{f.sim_rate:>10.2f}"
              f"{f.max_heartbeat_gap_s:>11.2f}s{f.texts_to_monitor:>7}"
              f"{'yes' if f.monitor_answered else 'NO':>10}"
              f"{f.rss_before_mb:>8.0f}->{f.rss_after_mb:<6.0f}", flush=True)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
