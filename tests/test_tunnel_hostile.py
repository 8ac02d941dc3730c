"""Hostile tunnel files: every bad file is one ``TunnelError`` line, never a traceback or a hang.

Explicit cases for each failure the security review found, then property tests (hypothesis):
random mutations of the shipped tunnel files and random TOML documents must either load as a
valid ``Tunnel`` or raise ``TunnelError`` with one line naming the file.

Fuzzing budget: seeded and short in CI (200 examples each, ``derandomize=True``). For a long
run set ``BEE_FUZZ_EXAMPLES``, e.g. ``BEE_FUZZ_EXAMPLES=20000 .venv/bin/python -m pytest -q
tests/test_tunnel_hostile.py`` (still derandomized unless ``BEE_FUZZ_RANDOM=1`` is set too).
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import tunnels
from tunnels import TunnelError

BASIC = (tunnels.TUNNEL_DIR / "basic.toml").read_text()
BAFFLES = (tunnels.TUNNEL_DIR / "baffles.toml").read_text()
HUGE = "1" + "0" * 400


def _write(tmp_path: Path, text: str | bytes, name: str = "bad.toml") -> Path:
    p = tmp_path / name
    p.write_bytes(text.encode() if isinstance(text, str) else text)
    return p


def _one_line(path: Path, *fragments: str) -> str:
    """Load path, expect a TunnelError of one line that names the file and the fragments."""
    with pytest.raises(TunnelError) as err:
        tunnels.load(path)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{path}: "), msg
    for f in fragments:
        assert f in msg, msg
    return msg


def _replace(tmp_path: Path, old: str, new: str, text: str = BASIC) -> Path:
    assert old in text, old
    return _write(tmp_path, text.replace(old, new, 1))


# --- the review's findings, one by one (each raised something else, or nothing, before) ------

@pytest.mark.parametrize(("old", "new", "field"), [
    ("wall_height = 3.0", f"wall_height = {HUGE}", "geometry.wall_height"),
    ("bounds_x = [-7.0, 27.0]", f"bounds_x = [-7.0, {HUGE}]", "geometry.bounds_x[1]"),
    ("port = [[-5, -2.1]", f"port = [[-5, -{HUGE}]", "walls.port[0][1]"),
    ("index = 1", f"index = {HUGE}", "index"),
])
def test_huge_integer(tmp_path: Path, old: str, new: str, field: str) -> None:
    _one_line(_replace(tmp_path, old, new), f"{field}: ")


def test_integer_too_long_for_python_to_read(tmp_path: Path) -> None:
    _one_line(_replace(tmp_path, "wall_height = 3.0", "wall_height = 1" + "0" * 5000),
              "not valid TOML")


def test_deep_nesting(tmp_path: Path) -> None:
    deep = "[" * 50_000 + "]" * 50_000
    _one_line(_replace(tmp_path, "dx = 1 ", f"dx = {deep} "), "nested too deeply")


def test_bad_utf8_names_the_file(tmp_path: Path) -> None:
    _one_line(_write(tmp_path, BASIC.encode().replace(b"easier", b"eas\xffier")), "not UTF-8")


def test_index_true_is_not_an_integer(tmp_path: Path) -> None:
    _one_line(_replace(tmp_path, "index = 1", "index = true"), "index: ", "integer")


@pytest.mark.parametrize(("old", "new", "field"), [
    ("port = [[-5, -2.1]", 'port = [["-5", -2.1]', "walls.port[0][0]"),
    ("starboard = [[-5, 2.1], [25, 2.1]]", 'starboard = [[-5, 2.1], [25, "2.1"]]',
     "walls.starboard[1][1]"),
    ("x = 1.6", 'x = "1.6"', "columns[0].x"),
    ("y = [-1, 1]", 'y = [-1, "1"]', "spawn.train.y[1]"),
])
def test_string_where_a_number_goes(tmp_path: Path, old: str, new: str, field: str) -> None:
    _one_line(_replace(tmp_path, old, new), f"{field}: ", "must be a number")


def test_string_baffle_vertex(tmp_path: Path) -> None:
    path = _replace(tmp_path, "[[4.39, 28]", '[["4.39", 28]', BAFFLES)
    _one_line(path, "baffles[0].vertices[0][0]: must be a number")


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "+nan", "1e400"])
@pytest.mark.parametrize(("old", "new", "field"), [
    ("bounds_x = [-7.0, 27.0]", "bounds_x = [{}, 27.0]", "geometry.bounds_x[0]"),
    ("goal_x = 20.0", "goal_x = {}", "geometry.goal_x"),
    ("wall_height = 3.0", "wall_height = {}", "geometry.wall_height"),
    ("port = [[-5, -2.1]", "port = [[{}, -2.1]", "walls.port[0][0]"),
    ("x = 12.5", "x = {}", "columns[1].x"),
    ("dy = 1 ", "dy = {} ", "columns[0].dy"),
    ("x = [-4.0, -3.0]", "x = [{}, -3.0]", "spawn.test.x[0]"),
])
def test_nan_and_inf_rejected_everywhere(tmp_path: Path, bad: str, old: str, new: str,
                                         field: str) -> None:
    _one_line(_replace(tmp_path, old, new.format(bad)), f"{field}: ")


def test_infinite_bounds(tmp_path: Path) -> None:
    _one_line(_replace(tmp_path, "bounds_x = [-7.0, 27.0]", "bounds_x = [-inf, inf]"),
              "geometry.bounds_x[0]: must be finite")


def test_tiny_column_and_multiline_key(tmp_path: Path) -> None:
    _one_line(_replace(tmp_path, "dx = 1 ", "dx = 5e-324 "), "columns[0].dx: ", "below the least")
    key = 'name = "basic"\n"a\\nb\\rc" = 1'  # a key with a newline and a carriage return
    _one_line(_replace(tmp_path, 'name = "basic"', key), "unknown key")


BAFFLE_TUNNEL = BASIC.split("[[columns]]")[0] + "{baffles}" + BASIC[BASIC.index("[spawn.train]"):]


@pytest.mark.parametrize(("vertices", "closed"), [
    ("[[8, -2.1], [10, -2.1], [10, 2.1], [8, 2.1]]", True),  # wall to wall
    ("[[8, -2.1], [10, -2.1], [9, 1.7]]", True),  # 0.4 m gap, under the 0.68 m vehicle
    ("[[8, -2.1], [10, -2.1], [9, 1.0]]", False),  # 1.1 m gap: passable
])
def test_baffles_that_close_the_tunnel(tmp_path: Path, vertices: str, closed: bool) -> None:
    path = _write(tmp_path, BAFFLE_TUNNEL.format(baffles=f"[[baffles]]\nvertices = {vertices}\n"))
    if closed:
        _one_line(path, "baffles: no gap wider than the vehicle's 0.68 m from spawn.train")
    else:
        assert len(tunnels.load(path).baffles) == 1


def test_staggered_baffles_without_a_diagonal_way(tmp_path: Path) -> None:
    # Every cross-section has a 1.1 m gap, but the way from one to the next is a 0.2 m slot.
    two = ("[[baffles]]\nvertices = [[8, -2.1], [10, -2.1], [10, 1.0], [8, 1.0]]\n"
           "[[baffles]]\nvertices = [[10.2, 2.1], [12, 2.1], [12, -1.0], [10.2, -1.0]]\n")
    _one_line(_write(tmp_path, BAFFLE_TUNNEL.format(baffles=two)), "baffles: no gap")
    wide = two.replace("10.2", "11.0")  # a 1 m slot: passable
    assert len(tunnels.load(_write(tmp_path, BAFFLE_TUNNEL.format(baffles=wide))).baffles) == 2



# --- limits, checked before heavy work --------------------------------------------------------

def test_file_size_limit(tmp_path: Path) -> None:
    path = _write(tmp_path, BASIC + "#" * tunnels.MAX_FILE_BYTES)
    _one_line(path, f"larger than the limit of {tunnels.MAX_FILE_BYTES} bytes")


def _basic_dict() -> dict[str, Any]:
    return tunnels.loader.tomllib.loads(BASIC)


@pytest.mark.parametrize(("where", "limit", "field"), [
    ("columns", "MAX_COLUMNS", "columns: "),
    ("port", "MAX_WALL_POINTS", "walls.port: "),
    ("baffles", "MAX_BAFFLES", "baffles: "),
])
def test_count_limits(where: str, limit: str, field: str) -> None:
    n = getattr(tunnels, limit) + 1
    d = _basic_dict()
    if where == "columns":
        d["columns"] = [{"x": 0.0, "y": 0.0, "dx": 0.1, "dy": 0.1}] * n
    elif where == "port":
        d["walls"]["port"] = [[-5 + 30 * k / n, -2.1] for k in range(n)]
    else:
        d["baffles"] = [{"vertices": [[1, -2.1], [2, -2.1], [1.5, -2]]}] * n
    with pytest.raises(TunnelError, match=f"{field}.*limit of {getattr(tunnels, limit)}"):
        tunnels.from_dict(d, source="t.toml")


def test_many_columns_validate_fast() -> None:
    # 3,000 columns on a 1 m grid: the old all-pairs loader took minutes; now well under 3 s.
    d = _basic_dict()
    d["walls"] = {"port": [[-5, -2.1], [400, -2.1]], "starboard": [[-5, 2.1], [400, 2.1]]}
    d["columns"] = [{"x": 1.0 + k // 8 * 1.0, "y": -1.75 + k % 8 * 0.5, "dx": 0.3, "dy": 0.3}
                    for k in range(3000)]
    t0 = time.perf_counter()
    assert len(tunnels.from_dict(d).columns) == 3000
    assert time.perf_counter() - t0 < 3.0


def test_overlap_found_among_many() -> None:
    d = _basic_dict()
    d["walls"] = {"port": [[-5, -2.1], [400, -2.1]], "starboard": [[-5, 2.1], [400, 2.1]]}
    d["columns"] = [{"x": 1.0 + k, "y": 0.0, "dx": 0.5, "dy": 0.5} for k in range(300)]
    d["columns"].append({"x": 150.3, "y": 0.2, "dx": 0.2, "dy": 0.6})  # touches columns[149]
    with pytest.raises(TunnelError, match=r"columns\[300\]: .* overlaps columns\[149\]"):
        tunnels.from_dict(d)


# --- odd paths ---------------------------------------------------------------------------------

def test_directory_missing_and_empty(tmp_path: Path) -> None:
    (tmp_path / "dir.toml").mkdir()
    for path, fragment in ((tmp_path, "is a directory"), (tmp_path / "dir.toml", "is a directory"),
                           (tmp_path / "missing.toml", "no such tunnel file"),
                           (_write(tmp_path, ""), "empty file"),
                           (_write(tmp_path, "  \n\n", "blank.toml"), "empty file")):
        with pytest.raises(TunnelError) as err:
            tunnels.load(path)
        assert "\n" not in str(err.value) and fragment in str(err.value), str(err.value)
        assert str(err.value).startswith(str(path))


# --- property tests ---------------------------------------------------------------------------

FUZZ = settings(
    max_examples=int(os.environ.get("BEE_FUZZ_EXAMPLES", "200")),
    derandomize=os.environ.get("BEE_FUZZ_RANDOM") != "1", deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

HOSTILE = st.one_of(
    st.sampled_from(['"text"', "true", "false", HUGE, "-" + HUGE, "nan", "inf", "-inf", "1e400",
                     "[]", "{}", '[1, "a"]', "[[1, 2]]", "0", "-1", "1e-300", "'1.5'",
                     "[" * 2000 + "]" * 2000, "{x = 1}", "[nan, inf]", "[1, 2, 3]"]),
    st.integers(-10**30, 10**30).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(
        lambda f: "nan" if math.isnan(f) else ("inf" if f > 0 else "-inf") if math.isinf(f)
        else repr(f)),
)


def _check(path: Path) -> None:
    try:
        t = tunnels.load(path)
    except TunnelError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith(f"{path}: "), msg
    else:
        assert isinstance(t, tunnels.Tunnel) and t.flight_height < t.wall_height


@FUZZ
@given(base=st.sampled_from([BASIC, BAFFLES]), data=st.data())
def test_mutated_tunnel_file_loads_or_fails_in_one_line(tmp_path: Path, base: str,
                                                        data: st.DataObject) -> None:
    lines = base.splitlines()
    for _ in range(data.draw(st.integers(1, 3))):
        k = data.draw(st.sampled_from([i for i, ln in enumerate(lines) if " = " in ln]))
        key = lines[k].split(" = ")[0]
        action = data.draw(st.sampled_from(["value", "value", "delete", "element"]))
        if action == "delete":
            lines[k] = ""
        elif action == "element" and "[" in lines[k]:
            head, _, tail = lines[k].partition("[")
            lines[k] = f"{head}[{data.draw(HOSTILE)}, {tail}"
        else:
            lines[k] = f"{key} = {data.draw(HOSTILE)}"
    _check(_write(tmp_path, "\n".join(lines) + "\n", "fuzz.toml"))


def _toml(value: Any) -> str:
    """A tiny TOML writer for inline values (str, bool, int, float, list, dict)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") \
            if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml(v)}" for k, v in value.items()) + "}"


KEYS = st.sampled_from(["name", "index", "description", "geometry", "walls", "columns",
                        "baffles", "spawn", "x", "y", "dx", "dy", "height", "vertices", "train",
                        "test", "port", "starboard", "wall_height", "flight_height", "goal_x",
                        "bounds_x", "other"])
SCALARS = st.one_of(st.booleans(), st.integers(-10**500, 10**500), st.floats(), st.text(max_size=8))
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(KEYS, inner, max_size=5)), max_leaves=30)


@FUZZ
@given(doc=st.dictionaries(KEYS, VALUES, max_size=9))
def test_random_toml_document_loads_or_fails_in_one_line(tmp_path: Path, doc: dict) -> None:
    text = "".join(f"{json.dumps(k)} = {_toml(v)}\n" for k, v in doc.items())
    _check(_write(tmp_path, text, "random.toml"))


@FUZZ
@given(doc=st.fixed_dictionaries({}, optional={k: VALUES for k in (
    "name", "index", "geometry", "walls", "columns", "baffles", "spawn")}))
def test_random_structure_from_dict_loads_or_fails_in_one_line(doc: dict) -> None:
    base = _basic_dict()
    base.update(doc)
    try:
        tunnels.from_dict(base, source="dict")
    except TunnelError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("dict: ")
