"""`bee-sitl router`: a Zenoh router, the meeting point of many vehicles (docs/router.md).

Zenoh's own router, opened from the same ``zenoh`` library as every other process
(``zenoh.open`` of a config with ``mode: "router"``), not a relay of ours: sims, fly processes,
recorders and viewers join it as clients (``--zenoh-mode client --zenoh-connect ENDPOINT``) and
it routes each sample only to the sessions subscribed to its key, so ``bee/3/flow`` reaches
vehicle 3's fly and the recorder, not vehicle 1's fly. ``--connect`` joins other routers
(another machine's), which then route between their clients as one network. Multicast
scouting is off: the router announces itself nowhere, vehicles find it by its endpoint.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from bee_sitl.config import option
from bee_sitl.frames import DEFAULT_ENDPOINT, ZENOH_CONFIG_OPTION, parse_endpoint


@dataclass
class RouterConfig:
    """``bee-sitl router``: every default here is the command's default."""

    listen: tuple[str, ...] = field(default=(DEFAULT_ENDPOINT,), metadata=option(
        "endpoint to listen on (repeatable); tcp/0.0.0.0:7447 lets other machines in: read "
        "docs/router.md on securing it first", parse=parse_endpoint, repeat=True,
        metavar="ENDPOINT"))
    connect: tuple[str, ...] = field(default=(), metadata=option(
        "another router to join (repeatable): their clients reach each other",
        parse=parse_endpoint, repeat=True, metavar="ENDPOINT"))
    zenoh_config: str | None = field(default=None, metadata=option(**ZENOH_CONFIG_OPTION))
    duration: float | None = field(default=None, metadata=option(
        "wall seconds, then stop (default: until Ctrl-C or SIGTERM)", parse=float,
        positive=True))


def router_config(cfg: RouterConfig) -> Any:
    """The Zenoh config of the router: mode router, the given endpoints, multicast scouting
    off; with ``--zenoh-config`` it starts from that file (TLS, users, access control: at a
    router they guard every vehicle at once) and only those three are the command line's."""
    from bee_sitl.frames import zenoh_config

    return zenoh_config(listen=list(cfg.listen), connect=list(cfg.connect),
                        config_file=cfg.zenoh_config, mode="router")


def run(cfg: RouterConfig) -> int:
    """Route until SIGINT/SIGTERM (or ``--duration``); one line on stdout once it listens."""
    import zenoh

    from bee_sitl.frames import open_session

    # Zenoh's own errors on stderr (RUST_LOG=warn or =debug says more): a transport the router
    # closed (a subscriber that stopped reading for 5 s loses what was queued for it) is news
    zenoh.init_log_from_env_or("error")
    session = open_session(router_config(cfg))  # a busy port: one OSError line
    stop = threading.Event()
    before = {sig: signal.signal(sig, lambda *_: stop.set())
              for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        where = " ".join(cfg.listen)
        print(f"router: listening on {where} (Zenoh router {session.zid()}); join with "
              f"--zenoh-mode client --zenoh-connect {cfg.listen[0]}", flush=True)
        if cfg.connect:  # Zenoh keeps trying in the background until they answer
            print(f"router: connecting to {' '.join(cfg.connect)}", flush=True)
        end = None if cfg.duration is None else time.monotonic() + cfg.duration
        while not stop.wait(0.5) and (end is None or time.monotonic() < end):
            pass
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
        session.close()
    print("router: stopped", file=sys.stderr, flush=True)
    return 0
