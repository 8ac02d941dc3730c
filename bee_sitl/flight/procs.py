"""The launcher's child processes: free loopback ports, children that are always ended, their
output relayed line by line under a name, and the sim's camera options for a checkpoint.

Shared by the one-vehicle launcher (``launch``) and the many-vehicle one (``fleet``), so both
start and end their children alike.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterable
from typing import IO, Any

from bee_sitl.camera import CameraConfig


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_ports(n: int, taken: Iterable[int] = ()) -> list[int]:
    """``n`` distinct free loopback ports, none of ``taken``: the kernel may hand out a port
    it just gave (each probe's socket is closed), and two vehicles must never share one."""
    seen, out = set(taken), []
    while len(out) < n:
        p = free_port()
        if p not in seen:
            seen.add(p)
            out.append(p)
    return out


_write = threading.Lock()  # relayed lines from several children never interleave mid-line


class Relay:
    """A child's output (stdout and stderr merged), each line written to ``to`` under
    ``prefix`` as it comes, and kept: a reader waits for a line (``wait_for``) without
    blocking on the pipe, and a chatty child never fills its pipe and stalls."""

    def __init__(self, stream: IO[str], prefix: str, to: IO[str] | None = None) -> None:
        self.lines: list[str] = []
        self.ended = False  # the child closed its output: it exited
        self._new = threading.Condition()
        self._thread = threading.Thread(target=self._pump, args=(stream, prefix, to),
                                        daemon=True)
        self._thread.start()

    def _pump(self, stream: IO[str], prefix: str, to: IO[str] | None) -> None:
        out = to or sys.stderr
        for line in stream:
            with _write:
                out.write(prefix + line if line.endswith("\n") else f"{prefix}{line}\n")
                out.flush()
            with self._new:
                self.lines.append(line.rstrip("\n"))
                self._new.notify_all()
        with self._new:
            self.ended = True
            self._new.notify_all()

    def wait_for(self, start: str, timeout: float) -> str | None:
        """The first line that begins with ``start``, or None at EOF or after ``timeout``."""
        deadline = time.monotonic() + timeout
        with self._new:
            while True:
                hit = next((ln for ln in self.lines if ln.startswith(start)), None)
                left = deadline - time.monotonic()
                if hit is not None or self.ended or left <= 0:
                    return hit
                self._new.wait(left)

    def join(self, timeout: float = 5.0) -> None:
        self._thread.join(timeout)


class Children:
    """Child processes that are always ended: terminate, then kill after a grace period."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []
        self.relays: dict[int, Relay] = {}

    def start(self, args: list[str], prefix: str | None = None, **kw: Any) -> subprocess.Popen:
        """Start a child; with ``prefix``, its output is relayed to stderr under that name
        (``relay(p)``), so several children's lines stay readable."""
        if prefix is not None:
            kw.update(stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
        p = subprocess.Popen(args, **kw)
        self.procs.append(p)
        if prefix is not None:
            self.relays[p.pid] = Relay(p.stdout, prefix)
        return p

    def relay(self, p: subprocess.Popen) -> Relay:
        return self.relays[p.pid]

    def stop(self, grace: float = 5.0) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        deadline = time.monotonic() + grace
        for p in self.procs:
            try:
                p.wait(max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for r in self.relays.values():  # their last lines written before the caller goes on
            r.join(1.0)


def camera_args(cam: dict[str, Any]) -> list[str]:
    """The sim's camera options for a checkpoint's camera (as it stores it): the flow it was
    trained on, estimated the same way, not the sim's defaults."""
    c = CameraConfig(**cam)
    e = c.estimator
    return (["--size", f"{c.width}x{c.height}"]
            + (["--log-magnitude"] if c.log_magnitude else [])
            + ["--flow-source", c.source, "--flow-estimator", e.method,
               "--estimator-scale", str(e.scale), "--dis-preset", e.preset,
               "--dis-stride", str(e.patch_stride), "--dis-iterations", str(e.iterations)])
