"""Long calls (an agent's training) on a pool of local processes or as Ray tasks, one
interface for both: ``run_calls(fn, calls, workers, ray)``.

Each call is ``fn(*args, queue)`` in a process of its own (spawned: nothing of the parent's
torch or numba state is shared), ``workers`` at a time; what it puts on ``queue`` reaches the
caller's ``on_message`` as it arrives (progress bars), its return value ``on_result``. With
``ray`` the same calls are Ray tasks (``bee_sitl.learning.cluster``). A call that raises or
whose process dies is reported as one line; SIGTERM stops the calls as Ctrl-C does, so no
worker outlives its parent.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from queue import Empty
from typing import Any

__all__ = ["Tagged", "backend", "run_calls"]


@contextmanager
def backend(ray: str | None, workers: int | None = None) -> Iterator[None]:
    """A command's Ray session around all its work (``ray``: an address; ``workers``: the CPUs
    of a local instance it starts), so a missing Ray or a head that does not answer is one
    line before anything is written, and Ray starts once; without ``ray``, nothing."""
    if ray is None:
        yield
        return
    from bee_sitl.learning import cluster

    with cluster.session(ray, num_cpus=workers):
        yield


class Tagged:
    """A queue for ``train_agent``, whose ``(agent, epoch, validated)`` it passes on as
    ``(job, epoch, validated)``: several runs share one queue, and their agent numbers."""

    def __init__(self, queue: Any, job: int) -> None:
        self.queue, self.job = queue, job

    def put(self, item: tuple) -> None:
        self.queue.put((self.job, *item[1:]))


class _Inbox:
    """A call's side of the local queue: its messages, told apart from the pool's own."""

    def __init__(self, queue: Any) -> None:
        self.queue = queue

    def put(self, item: Any) -> None:
        self.queue.put(("msg", item))


def _worker(fn: Callable[..., Any], args: tuple, index: int, queue: Any) -> None:
    try:
        queue.put(("done", index, fn(*args, _Inbox(queue))))
    except Exception as exc:  # reported by the parent as one line
        queue.put(("error", index, f"{type(exc).__name__}: {exc}"))


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def run_calls(fn: Callable[..., Any], calls: Sequence[tuple], workers: int,
              ray: str | None = None, on_message: Callable[[Any], None] | None = None,
              on_result: Callable[[int, Any], None] | None = None) -> dict[int, str]:
    """``fn(*args, queue)`` for each args of ``calls``: ``workers`` local processes at a
    time, or with ``ray`` (an address, ``bee_sitl.config.parse_ray_address``) Ray tasks of one
    CPU. Returns the failed calls' one-line reasons by index."""
    stop_on_term = threading.current_thread() is threading.main_thread()
    if stop_on_term:  # SIGTERM as Ctrl-C: the workers are stopped, not orphaned
        old_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        if ray is not None:
            from bee_sitl.learning import cluster

            return cluster.run_calls(fn, calls, ray, on_message, on_result)
        return _local(fn, calls, workers, on_message, on_result)
    finally:
        if stop_on_term:
            signal.signal(signal.SIGTERM, old_term)


def _local(fn: Callable[..., Any], calls: Sequence[tuple], workers: int,
           on_message: Callable[[Any], None] | None,
           on_result: Callable[[int, Any], None] | None) -> dict[int, str]:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    todo = list(range(len(calls)))
    procs: dict[int, Any] = {}
    errors: dict[int, str] = {}
    try:
        while todo or procs:
            while todo and len(procs) < workers:
                i = todo.pop(0)
                p = ctx.Process(target=_worker, args=(fn, tuple(calls[i]), i, queue),
                                daemon=True)
                p.start()
                procs[i] = p
            try:
                what, *rest = queue.get(timeout=5.0)
            except Empty:
                for i, p in list(procs.items()):
                    if not p.is_alive():
                        procs.pop(i).join()
                        errors[i] = f"worker died (exit status {p.exitcode})"
                continue
            if what == "msg":
                if on_message:
                    on_message(rest[0])
                continue
            i, value = rest
            procs.pop(i).join()
            if what == "error":
                errors[i] = value
            elif on_result:
                on_result(i, value)
    finally:
        for p in procs.values():
            p.terminate()
            p.join()
    return errors
