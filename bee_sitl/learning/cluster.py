"""Ray as a back end (``--ray``): calls as Ray tasks of one CPU, their progress through a Ray
queue, their results or one-line errors back; the only module that imports ``ray``.

Ray is an optional dependency (``pip install bee-sitl[cluster]``), imported here lazily, so the
default install never loads it. ``session`` joins a cluster or starts a local instance, and
always shuts down what it started. A local instance binds 127.0.0.1 only: on Linux Ray takes
the machine's outward address for the node (even when told 127.0.0.1, which it "resolves") and
its gRPC servers then listen on every interface; ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, Ray's
own switch for a single-machine Ray (its default on macOS and Windows), keeps the node on
127.0.0.1 and every server on loopback (Ray reads it when imported; imported earlier, its
constant is set to match). It does not change a cluster given by address, whose nodes have
their own addresses; it keeps a head's 127.0.0.1 (``--ray 127.0.0.1:6379``) as it is.

A task runs ``fn(*args, queue)`` with the driver's ``sys.argv`` (checkpoints record the command
that trained them, as in a spawned process); the queue is ``ray.util.queue.Queue``, whose
``put`` is the one ``train_agent`` calls. Ray retries a task whose worker died (a node lost);
an exception a task raises is reported, not retried.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

__all__ = ["LOCAL_ONLY", "require", "run_calls", "session"]

LOCAL_ONLY = ("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # see the module's docstring
POLL_S = 0.5  # s between looks at the queue while tasks run


def require() -> Any:
    """The ``ray`` module, or one clear line saying how to get it."""
    os.environ.setdefault(*LOCAL_ONLY)
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no reports to Ray's servers
    try:
        import ray
        from ray._private import ray_constants
    except ImportError:
        raise ValueError("--ray: Ray is not installed; pip install 'bee-sitl[cluster]'") \
            from None
    if os.environ[LOCAL_ONLY[0]] == LOCAL_ONLY[1]:  # ray imported before this set it: its
        ray_constants.ENABLE_RAY_CLUSTER = False  # constant read the environment then
    return ray


@contextmanager
def session(address: str = "auto", num_cpus: int | None = None) -> Iterator[Any]:
    """Ray for the block: ``auto`` joins the cluster this machine is part of (``RAY_ADDRESS``,
    or the last ``ray start`` here) or else starts a local instance with ``num_cpus`` (default:
    the cores); ``local`` always starts one; ``HOST:PORT`` joins that head. What it started it
    shuts down; a Ray the caller initialised is used as it is and left running."""
    ray = require()
    if ray.is_initialized():
        yield ray
        return
    quiet = {"include_dashboard": False, "log_to_driver": False,
             "logging_level": logging.WARNING}  # workers' output would break the bars
    main = threading.current_thread() is threading.main_thread()
    on_term = signal.getsignal(signal.SIGTERM) if main else None
    if address == "auto":
        # Ray's own choice (RAY_ADDRESS, else the last `ray start` on this machine) if it
        # answers: a crashed cluster's stale address would have ray.init retry for minutes.
        from ray._private.services import canonicalize_bootstrap_address

        try:
            found = canonicalize_bootstrap_address("auto")
        except ConnectionError:  # Ray's word for "no cluster on this machine"
            found = None
        address = found if found and _answers(found) else "local"
    if address == "local":
        ray.init(address="local", num_cpus=num_cpus, _node_ip_address="127.0.0.1", **quiet)
    else:
        if not _answers(address):
            raise ValueError(f"--ray {address}: no Ray head answers there; start one with "
                             "`ray start --head --port PORT` (docs/cluster.md)")
        try:
            ray.init(address=address, **quiet)
        except (ConnectionError, RuntimeError) as exc:
            raise ValueError(f"--ray {address}: cannot join the Ray cluster there: "
                             f"{str(exc).strip().splitlines()[0]}") from None
    if on_term is not None:  # ray.init makes SIGTERM exit at once; the caller's stops the tasks
        signal.signal(signal.SIGTERM, on_term)
    try:
        yield ray
    finally:
        ray.shutdown()


def _answers(address: str) -> bool:
    """Whether something listens at a head's HOST:PORT: asked first, as Ray itself would retry
    its connection for minutes."""
    host, _, port = address.rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=5.0).close()
    except OSError:
        return False
    return True


def _task(fn: Callable[..., Any], args: tuple, argv: list[str], queue: Any) -> Any:
    """One call in a Ray worker, seeing the driver's command line."""
    sys.argv = list(argv)
    return fn(*args, queue)


def _reason(exc: BaseException) -> str:
    """A failed task as one line: the exception the call raised, else what Ray says."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        return f"{type(cause).__name__}: {cause}"
    return f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc) else ''}"


def run_calls(fn: Callable[..., Any], calls: Sequence[tuple], address: str,
              on_message: Callable[[Any], None] | None = None,
              on_result: Callable[[int, Any], None] | None = None) -> dict[int, str]:
    """``fn(*args, queue)`` for each args of ``calls`` as Ray tasks of one CPU each, in a
    ``session(address)``. What the calls put on the queue goes to ``on_message`` as it
    arrives, each call's return value to ``on_result(index, value)`` (after its messages);
    returns the failed calls' one-line reasons by index. Ctrl-C cancels the running tasks."""
    with session(address) as ray:
        from ray.util.queue import Queue

        queue = Queue(actor_options={"num_cpus": 0})
        remote = ray.remote(num_cpus=1)(_task)
        refs = {remote.remote(fn, tuple(args), sys.argv, queue): i
                for i, args in enumerate(calls)}
        errors: dict[int, str] = {}

        def drain() -> None:
            n = queue.qsize()
            for msg in queue.get_nowait_batch(n) if n else []:
                if on_message:
                    on_message(msg)

        try:
            while refs:
                ready, _ = ray.wait(list(refs), num_returns=1, timeout=POLL_S)
                drain()  # a call's puts return once queued: all of a finished one's are here
                for ref in ready:
                    i = refs.pop(ref)
                    try:
                        value = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        errors[i] = _reason(exc)
                    else:
                        if on_result:
                            on_result(i, value)
        finally:
            for ref in refs:  # interrupted: stop what still runs, here or on the cluster
                ray.cancel(ref, force=True)
            queue.shutdown(force=True)
            if refs:
                time.sleep(0.2)  # let the cancellations reach the raylets before a shutdown
    return errors
