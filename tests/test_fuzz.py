"""The MAVLink fuzz suite, short and seeded: each attack of benchmarks/fuzz.py for 2 s.

Against a `bee-sitl sim --speedup 1` process, with a well-behaved client connected: under every
attack the sim keeps real time (rate >= 0.8), the client's HEARTBEATs keep coming (no gap over
2 s: 1 s is the period), its own command is answered, it is not flooded with another client's
warnings (at most one a second), and the sim's memory does not grow by more than 50 MB.
`python benchmarks/fuzz.py --seconds 120` is the long run.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]
SECONDS = 2.0

_spec = importlib.util.spec_from_file_location(
    "fuzz", Path(__file__).resolve().parents[1] / "benchmarks" / "fuzz.py")
fuzz = importlib.util.module_from_spec(_spec)
sys.modules["fuzz"] = fuzz  # its dataclasses look their module up
_spec.loader.exec_module(fuzz)


@pytest.mark.parametrize("attack", list(fuzz.ATTACKS))
def test_the_sim_holds_under_attack(attack: str) -> None:
    f = fuzz.run_attack(attack, SECONDS, seed=1)
    assert f.sent_packets > 0
    assert f.sim_rate >= 0.8, f
    assert f.max_heartbeat_gap_s <= 2.0, f
    assert f.monitor_answered, f
    assert f.texts_to_monitor <= 2 * SECONDS + 2, f  # about one a second per kind of warning
    assert f.rss_after_mb - f.rss_before_mb < 50, f
