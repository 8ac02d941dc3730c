"""Config dataclasses as command lines (CleanRL's ``Args`` idea): field metadata, options, values.

Each job's options are one dataclass in the job's own module (``TrainConfig``, ``SimConfig``,
...), whose defaults are the only defaults. ``add_options`` adds one argparse option per field
that has ``option`` metadata, with the field's default; ``build`` makes the dataclass back from
the parsed arguments, checking the declared bounds with one-line errors. So the command line
and the Python API cannot disagree.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

T = TypeVar("T")


def option(help: str, *, flag: str | None = None, parse: Callable[[str], Any] | None = None,
           choices: Sequence[str] | None = None, minimum: float | None = None,
           positive: bool = False, required: bool = False, metavar: str | None = None,
           repeat: bool = False, const: Any = None) -> dict[str, Any]:
    """Field metadata for ``dataclasses.field(metadata=...)``.

    ``help`` is the option's help (the default is appended from the field); ``flag`` replaces
    ``--field-name``; ``parse`` turns the typed text into the value; ``choices`` limits it;
    ``minimum``/``positive`` are checked with a one-line error; ``required`` makes it
    mandatory; ``repeat`` collects an option given several times into a tuple; ``const`` lets
    the option be given without a value (``--ray`` alone), meaning ``const``.
    """
    return {"cli": {"help": help, "flag": flag, "parse": parse, "choices": choices,
                    "minimum": minimum, "positive": positive, "required": required,
                    "metavar": metavar, "repeat": repeat, "const": const}}


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _one_line(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """A field's own parser, its ValueError message shown by argparse as the one-line error."""
    def typed(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    typed.__name__ = getattr(parse, "__name__", "value")
    return typed


def _show(value: Any) -> str:
    if isinstance(value, tuple | list):
        return ", ".join(str(v) for v in value) or "none"
    return str(value)


def add_options(parser: argparse.ArgumentParser | Any, cls: type,
                skip: tuple[str, ...] = (), only: tuple[str, ...] | None = None) -> None:
    """One option per annotated field of ``cls`` (a dataclass), defaults from the fields.

    ``parser`` may be an argument group (a mutually exclusive one, say); ``skip`` and ``only``
    pick fields by name.
    """
    for f in dataclasses.fields(cls):
        meta = f.metadata.get("cli")
        if meta is None or f.name in skip or (only is not None and f.name not in only):
            continue
        default = _default(f)
        flag = meta["flag"] or "--" + f.name.replace("_", "-")
        help_text = meta["help"]
        positional = not flag.startswith("-")  # then flag must be the field's name
        kw: dict[str, Any] = {} if positional else {"dest": f.name}
        if isinstance(default, bool):
            kw["action"] = "store_false" if default else "store_true"
            if default:
                flag = meta["flag"] or "--no-" + f.name.replace("_", "-")
        else:
            parse = _one_line(meta["parse"]) if meta["parse"] else (
                type(default) if isinstance(default, int | float) else str)
            kw["type"] = parse
            if meta["choices"]:
                kw["choices"] = meta["choices"]
            if meta["metavar"]:
                kw["metavar"] = meta["metavar"]
            if meta["repeat"]:
                kw["action"] = "append"
            if meta.get("const") is not None:  # the flag alone means const
                kw["nargs"], kw["const"] = "?", meta["const"]
            if meta["required"] and not positional:
                kw["required"] = True
            elif default not in (None, "", ()) and not (isinstance(default, float)
                                                       and math.isinf(default)):
                help_text += f" (default: {_show(default)})"
        if not positional:
            kw["default"] = None if not isinstance(default, bool) else default
        parser.add_argument(flag, help=help_text, **kw)


def build(cls: type[T], args: argparse.Namespace, **extra: Any) -> T:
    """The dataclass from parsed arguments (absent options keep the field default)."""
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        meta = f.metadata.get("cli")
        if meta is None or getattr(args, f.name, None) is None:
            continue
        value = getattr(args, f.name)
        if meta["repeat"]:
            value = tuple(value)
        name = meta["flag"] or "--" + f.name.replace("_", "-")
        if isinstance(value, float) and math.isnan(value):
            raise ValueError(f"{name} nan: not a number")
        if meta["minimum"] is not None and value < meta["minimum"]:
            raise ValueError(f"{name} {value}: must be >= {meta['minimum']:g}")
        if meta["positive"] and not value > 0:
            raise ValueError(f"{name} {value}: must be positive")
        values[f.name] = value
    values.update(extra)
    return cls(**values)


def parse_numbers(text: str, count: int, flag: str, meaning: str) -> tuple[float, ...]:
    """'1,2,3' -> (1.0, 2.0, 3.0): ``count`` finite numbers; one clear line on anything else,
    naming the option and what it expects."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise ValueError(
            f"{flag} {text!r}: expected {meaning} ({count} numbers, comma-separated)")
    return values


def parse_wind(text: str) -> tuple[float, float]:
    """'0,1' -> (north, east) m/s, the velocity of the air (``--wind`` of sim and eval)."""
    return parse_numbers(text, 2, "--wind", "NORTH,EAST in m/s (a tunnel runs north: "
                         "EAST is the crosswind)")


# The wind options of every job that flies in it (sim, sitl, eval): one default, one help.
STILL_AIR = (0.0, 0.0)
WIND_OPTION: dict[str, Any] = {
    "help": "steady wind NORTH,EAST (m/s, where the air moves; EAST is the tunnel's "
            "crosswind), through JSBSim's atmosphere", "parse": parse_wind, "metavar": "N,E"}
GUST_OPTION: dict[str, Any] = {
    "help": "peak of gusts in random horizontal directions, m/s (0: none), through JSBSim's "
            "atmosphere", "minimum": 0.0}


def parse_ray_address(text: str) -> str:
    """``--ray``'s value: auto (a running cluster, else a local instance), local (a new local
    instance) or the HOST:PORT of a cluster's head; one clear line on anything else."""
    host, _, port = text.rpartition(":")
    if text in ("auto", "local") or (host and port.isdigit() and 0 < int(port) < 65536):
        return text
    raise ValueError(f"--ray {text!r}: expected auto, local or a cluster's HOST:PORT "
                     "(the head's `ray start --head --port`)")


# Ray as the back end of train, sweep and eval (bee_sitl/learning/cluster.py): one help.
RAY_OPTION: dict[str, Any] = {
    "help": "run on Ray (pip install bee-sitl[cluster]): --ray alone joins the cluster this "
            "machine is part of, else starts a local one on 127.0.0.1; --ray HOST:PORT joins "
            "that head (docs/cluster.md)", "parse": parse_ray_address, "const": "auto",
    "metavar": "ADDRESS"}
