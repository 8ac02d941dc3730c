"""Tunnel specs as users type them: ``"1-6"``, ``"1,2"``, ``"basic,three"``, ``"all"``, paths.

One parser for every command and config that names a set of tunnels, so ``--tunnels`` means
the same thing to ``train``, ``eval`` and ``plot`` and a bad name fails the same way.
"""

from __future__ import annotations

from collections.abc import Sequence

from .loader import available, load


def _name(part: str) -> str:
    """A shipped tunnel's name (from a name or paper index), or a path kept as given."""
    if part.endswith(".toml"):
        load(part)  # validate now, with the file's own one-line error
        return part
    return load(part).name


def parse_spec(spec: str | Sequence[str]) -> tuple[str, ...]:
    """Tunnel names (validated) from a spec string or a list of names, indices or paths.

    ``"1-6"`` is a range of paper indices, ``"all"`` every shipped tunnel; parts are
    separated by commas.
    """
    if not isinstance(spec, str):
        return tuple(_name(str(s)) for s in spec)
    if spec.strip() == "all":
        return tuple(available())
    out: list[str] = []
    for part in (p.strip() for p in spec.split(",")):
        lo, dash, hi = part.partition("-")
        if dash and lo.isdigit() and hi.isdigit():
            out += [load(str(i)).name for i in range(int(lo), int(hi) + 1)]
        else:
            out.append(_name(part))
    return tuple(out)
