"""`bee-sitl render`: arrays and picture on disk; bad input is one line and a non-zero exit."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bee_sitl.cli import main


def test_render_writes_arrays_and_picture(tmp_path: Path) -> None:
    out, png = tmp_path / "f.npz", tmp_path / "f.png"
    rc = main(["render", "--tunnel", "basic", "--pose", "-3,0,-1.5,0", "--velocity", "1.5,0,0",
               "--out", str(out), "--png", str(png)])
    assert rc == 0
    z = np.load(out)
    assert z["depth"].shape == (60, 80) and z["flow"].shape == (2, 60, 80)
    assert z["obs"].shape == (3, 60, 80) and z["obs"].dtype == np.float32
    # straight ahead down the 30 m tunnel, at the horizon: wall pixels at the image edges
    # show flow pointing outwards, i.e. u̇ < 0 on the left edge and > 0 on the right
    assert z["flow"][0, 29, 0] < 0 < z["flow"][0, 29, 79]
    assert math.isclose(float(z["focal_px"]), 80 / (2 * math.tan(math.radians(60))))
    assert png.stat().st_size > 10_000


def test_render_size_and_tunnel_path(tmp_path: Path) -> None:
    from tunnels import TUNNEL_DIR

    out = tmp_path / "big.npz"
    rc = main(["render", "--tunnel", str(TUNNEL_DIR / "three.toml"), "--pose", "-3,6,-1.5,10",
               "--size", "320x240", "--out", str(out)])
    assert rc == 0 and np.load(out)["obs"].shape == (3, 240, 320)


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--pose", "1,2"], "--pose '1,2': expected X,Y,Z,YAW"),
        (["--pose", "0,0,-1.5,0", "--velocity", "a,b,c"], "--velocity 'a,b,c': expected"),
        (["--pose", "0,0,-1.5,0", "--size", "80by60"], "--size '80by60': expected WIDTHxHEIGHT"),
        (["--pose", "0,0,-1.5,0", "--tunnel", "nowhere"], "nowhere: unknown tunnel"),
    ],
)
def test_bad_input_is_one_clear_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                     args: list[str], expected: str) -> None:
    rc = main(["render", *args, "--out", str(tmp_path / "x.npz")])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.startswith("bee-sitl render: error: ") and expected in err
    assert "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "x.npz").exists()


def test_console_script_runs(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("bee-sitl")
    res = subprocess.run([str(exe), "render", "--pose", "-3,0,-1.5,0", "--out",
                          str(tmp_path / "a.npz")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "wrote" in res.stdout
