"""Progress bars that stay readable in a log: tqdm on a terminal, plain lines elsewhere.

On a terminal a bar redraws in place. Written to a file or a pipe (CI, ``> log``), the same
bar would be a run of carriage returns; there it prints a plain line at most every
``LOG_INTERVAL`` seconds (and the last one), so a log of a long run reads top to bottom.
"""

from __future__ import annotations

import re
import sys
from typing import Any

LOG_INTERVAL = 30.0  # s between progress lines when stderr is not a terminal
_CONTROL = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")  # cursor moves of stacked bars


class _Lines:
    """A file for tqdm that turns each redraw into one line (repeats and blanks dropped)."""

    def __init__(self, out: Any) -> None:
        self.out = out
        self.last = ""

    def write(self, text: str) -> None:
        for part in re.split(r"[\r\n]", _CONTROL.sub("", text)):
            part = part.strip()
            if part and part != self.last:
                self.last = part
                print(part, file=self.out, flush=True)

    def flush(self) -> None:
        self.out.flush()


def interactive() -> bool:
    """True when stderr is a terminal (progress may redraw in place)."""
    return sys.stderr.isatty()


def bar(total: int, desc: str, unit: str, position: int | None = None, **kw: Any) -> Any:
    """A tqdm bar; on a terminal as usual, elsewhere as occasional plain lines."""
    from tqdm import tqdm

    if interactive():
        return tqdm(total=total, desc=desc, unit=unit, position=position, dynamic_ncols=True,
                    **kw)
    kw.pop("leave", None)
    return tqdm(total=total, desc=desc, unit=unit, file=_Lines(sys.stderr), ncols=80,
                ascii=True, mininterval=LOG_INTERVAL, maxinterval=LOG_INTERVAL, leave=True,
                **kw)
