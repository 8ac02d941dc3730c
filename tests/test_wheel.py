"""The package as a pip user gets it: a wheel installed outside the checkout runs the main job.

`pip install bee-sitl` gives the `bee-sitl` command but not `scripts/`, so the main job must be
`bee-sitl sitl`, and everything it reads (tunnels, airframe, parameter files, shipped agents)
must be package data. The wheel is built from a copy of the source tree (an in-tree build
would leave build/ and *.egg-info behind) and installed with --no-deps into a folder of its
own; the dependencies come from this environment. The flight runs from a temporary working
directory, and the test checks that the modules were imported from the installed copy.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SKIP = shutil.ignore_patterns(".git", ".venv", "runs", "figures", "build", "dist", "*.egg-info",
                              "__pycache__", ".pytest_cache", ".ruff_cache", ".hypothesis",
                              "*.mcap")

# one xdist worker (--dist loadgroup) runs the module, so the wheel is built and installed once
pytestmark = [pytest.mark.slow, pytest.mark.timeout(400), pytest.mark.xdist_group("wheel")]


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The wheel, built and installed into a fresh folder; returns that folder."""
    tmp = tmp_path_factory.mktemp("wheel")
    src, wheels, site = tmp / "src", tmp / "wheels", tmp / "site"
    shutil.copytree(ROOT, src, ignore=SKIP)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels),
                    str(src)], check=True, capture_output=True, timeout=300)
    (wheel,) = wheels.glob("bee_sitl-*.whl")
    subprocess.run([*pip, "install", "--no-deps", "--target", str(site), str(wheel)],
                   check=True, capture_output=True, timeout=300)
    return site


def run_installed(site: Path, cwd: Path, *args: str, timeout: float = 300) -> \
        subprocess.CompletedProcess[str]:
    """``args`` under the installed copy: it comes first on the path, ahead of the checkout's
    editable install, and the working directory holds nothing of the checkout."""
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_the_wheel_carries_the_data_the_main_job_reads(installed: Path, tmp_path: Path) -> None:
    res = run_installed(installed, tmp_path, "-c",
                        "import bee_sitl, tunnels, vehicle;"
                        "from bee_sitl.learning.checkpoint import shipped_agents;"
                        "from vehicle.airframe.params import load_params;"
                        "print(bee_sitl.__file__); print(len(tunnels.load('basic').columns));"
                        "print(len(shipped_agents())); print(len(load_params()));"
                        "print(len(shipped_agents('robust'))); print(len(tunnels.benchmark()));"
                        "from bee_sitl.laws import load_law;"
                        "print(load_law('bee-law').params.k_edge)")  # the laws' data files
    assert res.returncode == 0, res.stderr
    where, _columns, agents, params, robust, bench, _k_edge = res.stdout.split()
    assert Path(where).is_relative_to(installed)  # not the checkout's editable install
    assert int(agents) == 4 and int(params) > 0
    assert int(robust) == 4 and int(bench) == 64  # the robust set, the generated benchmark


def test_the_wheel_carries_the_firmware_data(installed: Path, tmp_path: Path) -> None:
    """What sim --physics-for px4 and --physics-for ardupilot read: the home's magnetic field,
    PX4's parameter file for the quad450 (its 4 rotors) and ArduPilot's."""
    res = run_installed(installed, tmp_path, "-c",
                        "from bee_sitl.flight.hil_sensors import magnetic_field;"
                        "from bee_sitl.flight.px4_params import PARAM_FILE, load;"
                        "from vehicle.airframe import ROOT_DIR;"
                        "from vehicle.autopilot import DEFAULT_HOME;"
                        "print(PARAM_FILE); print(load()['CA_ROTOR_COUNT']);"
                        "print(magnetic_field(DEFAULT_HOME).strength_gauss > 0);"
                        "print((ROOT_DIR / 'ardupilot-quad450.parm').is_file())")
    assert res.returncode == 0, res.stderr
    where, rotors, field, ardupilot = res.stdout.split()
    assert Path(where).is_relative_to(installed)
    assert (rotors, field, ardupilot) == ("4", "True", "True")


@pytest.mark.parametrize("entry", ["console script", "scripts/sitl.py"])
def test_the_main_job_flies_from_the_installed_wheel(installed: Path, tmp_path: Path,
                                                     entry: str) -> None:
    """The README's main job without the checkout: the wheel's `bee-sitl sitl`, and the thin
    `scripts/sitl.py` (copied out of the checkout) on the installed package."""
    if entry == "console script":
        script = installed / "bin" / "bee-sitl"
        assert script.is_file()
        cmd = [str(script), "sitl"]
    else:
        script = tmp_path / "sitl.py"
        shutil.copy(ROOT / "scripts" / "sitl.py", script)
        cmd = [str(script)]
    vehicle = {"console script": "w1", "scripts/sitl.py": "w2"}[entry]  # each its own pgrep
    res = run_installed(installed, tmp_path, *cmd, "--lockstep",
                        "--start", "air", "--tunnel", "basic", "--seed", "4", "--vehicle",
                        vehicle, "--out", "figs")
    assert res.returncode in (0, 1), res.stderr  # 1: the agent crashed; the stack still ran
    assert "outcome: " in res.stdout and "min clearance" in res.stdout
    assert (tmp_path / "figs" / "sitl_basic.png").is_file()
    left = subprocess.run(["pgrep", "-f", f"bee_sitl.cli (sim|fly) .*--vehicle {vehicle}"],
                          capture_output=True, text=True)
    assert left.stdout.strip() == ""


def test_bee_sitl_sitl_bad_tunnel_is_one_line(installed: Path, tmp_path: Path) -> None:
    res = run_installed(installed, tmp_path, "-m", "bee_sitl.cli", "sitl", "--tunnel",
                        "no-such-tunnel", timeout=120)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bee-sitl sitl: error: ")
