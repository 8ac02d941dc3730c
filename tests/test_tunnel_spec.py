"""Tunnel specs: what `--tunnels` accepts, checked against the shipped files' names and indices."""

from __future__ import annotations

from pathlib import Path

import pytest

import tunnels


def test_ranges_lists_names_and_all() -> None:
    assert tunnels.parse_spec("1-3") == ("basic", "three", "narrow")
    assert tunnels.parse_spec("basic,7") == ("basic", "empty")
    assert tunnels.parse_spec(" 2 , wide ") == ("three", "wide")
    assert len(tunnels.parse_spec("all")) == 8
    assert tunnels.parse_spec(["1", "baffles"]) == ("basic", "baffles")


def test_a_path_is_kept_and_validated(tmp_path: Path) -> None:
    path = tunnels.TUNNEL_DIR / "basic.toml"
    assert tunnels.parse_spec(str(path)) == (str(path),)
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n")
    with pytest.raises(ValueError, match=r"bad\.toml"):
        tunnels.parse_spec(f"1,{bad}")


def test_unknown_names_fail_with_the_choices() -> None:
    with pytest.raises(ValueError, match="nope: unknown tunnel; choose one of squished, basic"):
        tunnels.parse_spec("1,nope")
    with pytest.raises(ValueError, match="unknown tunnel"):
        tunnels.parse_spec("9-10")
