"""Several agents in spawned workers: their progress reaches the caller, a dead worker is one
clear line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bee_sitl.attention.agents import analyse_agents
from bee_sitl.learning.checkpoint import shipped_agents

AGENTS = shipped_agents()


def noise_frames(n: int) -> np.ndarray:
    return np.random.default_rng(0).random((n, 3, 60, 80)).astype(np.float32)


@pytest.mark.slow
def test_workers_report_progress_per_agent_and_match_the_serial_run() -> None:
    f = noise_frames(5)
    seen: list[tuple[int, int, int]] = []
    par = analyse_agents(AGENTS[:2], f, background=2, jobs=2,
                         progress=lambda a, d, t: seen.append((a, d, t)))
    serial = analyse_agents(AGENTS[:2], f, background=2, jobs=1, progress=False)
    np.testing.assert_allclose(par["maps"], serial["maps"], rtol=0, atol=1e-7)
    for a in (0, 1):
        done = [d for who, d, t in seen if who == a and t == len(f)]
        assert done == sorted(done) and done[-1] == len(f)
    assert {who for who, _, _ in seen} == {0, 1}


@pytest.mark.parametrize("progress", [False, True])
def test_an_unguarded_script_gets_one_clear_line(tmp_path: Path, progress: bool) -> None:
    script = tmp_path / "unguarded.py"
    script.write_text(
        "import numpy as np\n"
        "from bee_sitl.attention.agents import analyse_agents\n"
        "from bee_sitl.learning.checkpoint import shipped_agents\n"
        "f = np.zeros((4, 3, 60, 80), np.float32)\n"
        f"analyse_agents(shipped_agents()[:2], f, background=2, jobs=2, progress={progress})\n")
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    assert res.returncode == 1
    assert "RuntimeError: a SHAP worker process died; if analyse_agents runs from a script, " \
           "guard the script with `if __name__ == '__main__':`" in res.stderr
