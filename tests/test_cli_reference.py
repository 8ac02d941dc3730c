"""The generated command-line reference (docs/gen_cli_reference.py) misses nothing: every
subcommand, script and option the parsers have, each in its own section, and the defaults the
config dataclasses give. The expected sets come from the parsers, not from the generator."""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import re
from pathlib import Path

import pytest

from bee_sitl.cli import COMMANDS, _parser
from bee_sitl.flight.launch import LaunchConfig, parser

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("gen_cli_reference",
                                               REPO / "docs" / "gen_cli_reference.py")
gen = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gen)


@pytest.fixture(scope="module")
def sections() -> dict[str, str]:
    """The page's sections by title: `## `bee-sitl train` {...}` -> 'bee-sitl train'."""
    parts = re.split(r"^## `([^`]+)`.*$", gen.reference(), flags=re.MULTILINE)
    return dict(zip(parts[1::2], parts[2::2], strict=True))


def options(p: argparse.ArgumentParser) -> list[str]:
    return [s for a in p._actions if not isinstance(a, argparse._HelpAction)
            for s in (a.option_strings or [a.dest])]


def subparser(name: str) -> argparse.ArgumentParser:
    action = next(a for a in _parser(name)._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[name]


def documented(section: str) -> set[str]:
    """The options of a section's table: its rows' first cells, `--tunnel TUNNEL` -> --tunnel."""
    cells = re.findall(r"^\| `([^`]+)` \|", section, flags=re.MULTILINE)
    return {o.split()[0] for cell in cells for o in cell.split(", ")}


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_subcommand_and_option(sections: dict[str, str], name: str) -> None:
    assert documented(sections[f"bee-sitl {name}"]) == set(options(subparser(name)))
    assert f"(#bee-sitl-{name})" in sections["bee-sitl"]  # listed in the summary table


def test_every_script(sections: dict[str, str]) -> None:
    scripts = {p.name for p in (REPO / "scripts").glob("*.py")}
    assert {f"scripts/{s}" for s in scripts} <= set(sections)
    assert documented(sections["scripts/sitl.py"]) == set(options(parser()))


def row(section: str, option: str) -> list[str]:
    line = next(ln for ln in section.splitlines() if ln.startswith(f"| `{option} "))
    return [c.strip() for c in line.strip("|").split(" | ")]


def test_defaults_are_the_dataclass_defaults(sections: dict[str, str]) -> None:
    timeout = next(f for f in dataclasses.fields(LaunchConfig) if f.name == "timeout")
    assert timeout.default == 600.0  # as LaunchConfig reads
    for title in ("bee-sitl sitl", "scripts/sitl.py"):
        _, help_text, default, _ = row(sections[title], "--timeout")
        assert default == "`600.0`" and "default" not in help_text
    assert row(sections["bee-sitl sim"], "--start")[2:] == ["`ground`", "`ground`, `air`"]
    assert row(sections["bee-sitl record"], "--out")[2] == "required"
