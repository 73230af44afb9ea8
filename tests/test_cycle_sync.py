"""nodes.shells.base.CycleSync: messages of one cycle matched by stamp, stale stamps reported, a re-sent
complete cycle reported once (so nodes can re-send their outputs instead of advancing twice)."""

from __future__ import annotations

from nodes.shells.base import CycleSync


def test_complete_once_stale_reported_and_a_resent_cycle_repeated_once() -> None:
    stale: list[tuple[str, int, int]] = []
    repeats: list[int] = []
    sync = CycleSync(("a", "b"), on_stale=lambda t, k, last: stale.append((t, k, last)),
                     on_repeat=lambda: repeats.append(sync.last_done))
    assert sync.add("a", 0, "a0") is None
    assert sync.add("b", 0, "b0") == {"a": "a0", "b": "b0"}
    assert sync.add("a", 0, "a0 again") is None and not repeats  # half a re-send: nothing yet
    assert sync.add("b", 0, "b0 again") is None and repeats == [0]  # the whole cycle again: once
    assert sync.add("b", 5, "b5") is None
    assert sync.add("a", 5, "a5") == {"a": "a5", "b": "b5"}
    assert sync.add("a", 0, "late") is None and stale == [("a", 0, 5)]
    assert repeats == [0]
