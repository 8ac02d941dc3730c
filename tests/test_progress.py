"""Progress in a log: each redraw becomes one plain line, repeats and cursor moves dropped."""

from __future__ import annotations

import io

from bee_sitl import progress


def test_redraws_become_lines_without_repeats_or_control_codes() -> None:
    out = io.StringIO()
    lines = progress._Lines(out)
    lines.write("\ragent 0:  10%|#  | 1/10")
    lines.write("\ragent 0:  10%|#  | 1/10")  # the same redraw again: no new line
    lines.write("\x1b[A\ragent 0:  20%|## | 2/10\n")
    lines.write("\r          \r")  # a cleared bar: blanks only
    assert out.getvalue().splitlines() == ["agent 0:  10%|#  | 1/10", "agent 0:  20%|## | 2/10"]


def test_a_bar_in_a_log_prints_its_first_and_last_state(capsys) -> None:
    # pytest's captured stderr is not a terminal, as in CI or `> log`
    assert not progress.interactive()
    with progress.bar(100, "eval", "ep") as b:
        for _ in range(100):
            b.update()
    err = capsys.readouterr().err.splitlines()
    assert "\r" not in "".join(err)
    assert err[0].startswith("eval:   0%") and err[-1].startswith("eval: 100%")
    assert len(err) == 2  # nothing in between: far less than LOG_INTERVAL went by
