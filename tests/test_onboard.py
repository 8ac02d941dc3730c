"""fly's reading of the world's state channel: a crash the world reports ends the flight."""

from __future__ import annotations

from bee_sitl.flight.onboard import _note_crash


def test_a_reported_crash_is_kept_and_the_rest_ignored() -> None:
    crashes: list[str] = []
    for payload in (b'{"seq": 1, "crashed": null}', b"not json", b"[1, 2]", b'{"crashed": ""}'):
        _note_crash(payload, crashes)
    assert crashes == []  # nothing crashed, and no bad message is taken for a crash
    _note_crash(b'{"seq": 9, "crashed": "column 0", "source": "pose-from"}', crashes)
    _note_crash(b'{"seq": 10, "crashed": "port wall"}', crashes)
    assert crashes == ["column 0"]  # the first one is what the flight ended on
