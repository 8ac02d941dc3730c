"""The sim's clock after a stall: it goes on at its speed-up, it does not sprint to catch up.

A review saw 3.3 s of sim time flown in 0.3 s of wall time after a 3.3 s stall (6.6 m on the
last setpoint). Here one frame's render is made to take 2 s; afterwards the sim must advance at
most ``speedup`` x wall + one control period, and say on its state how long it fell behind.
"""

from __future__ import annotations

import threading
import time

import pytest

from bee_sitl.flight.launch import free_port
from bee_sitl.flight.sim import Sim, SimConfig

pytestmark = pytest.mark.timeout(60)
STALL_S = 2.0


def test_after_a_stall_the_sim_keeps_its_pace_and_reports_the_lag() -> None:
    sim = Sim(SimConfig(tunnel="empty", mavlink=("tcpin:127.0.0.1:0",), quiet=True,
                        listen=(f"tcp/127.0.0.1:{free_port()}",), vehicle="clk"))
    render, calls, stalled = sim.scene.render, [0], threading.Event()

    def slow_render(*a, **kw):
        calls[0] += 1
        if calls[0] == 20:  # one frame 2 s late: a stall of the whole loop
            time.sleep(STALL_S)
            stalled.set()
        return render(*a, **kw)

    sim.scene.render = slow_render
    worker = threading.Thread(target=sim.run, kwargs={"progress": False}, daemon=True)
    try:
        worker.start()
        assert stalled.wait(20)
        t0, w0 = sim.quad.state.t, time.monotonic()
        time.sleep(0.5)
        t1, w1 = sim.quad.state.t, time.monotonic()
    finally:
        sim.stopping = True
        worker.join(10)
        sim.close()
    # at 1x: 0.5 s of wall is at most 0.5 s + one 0.05 s period of sim time (a sprint would
    # fly the missed 2 s in a fraction of that)
    assert t1 - t0 <= (w1 - w0) + 0.05 + 1e-9
    assert sim.stalled_s >= STALL_S - 0.5 - 0.1  # behind by the stall less the 0.5 s allowed
