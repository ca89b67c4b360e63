"""Replay stamps a pending scan in place (_stamped_pending): the same fields as restamped's new
scan, the scan itself returned, taken out of the queue as before."""

from __future__ import annotations

import dataclasses
from collections import deque

import numpy as np
import pytest

from companion.recording.replay import (
    MATCH_TOLERANCE_S,
    SCAN_FIELDS,
    Replayer,
    ReplayResult,
    _next_pending,
    _ScannerDecoder,
    _stamped_pending,
    restamped,
)
from drivers.lms2xx.scan import Scan


def _scan(t: float) -> Scan:
    return Scan(
        np.array([1.0, np.nan]), np.array([0, 1], np.uint8), np.array([0.0, 0.5]), "cm", 7,
        t, partial_scan=2, interlaced=True, scan_index=9, telegram_index=11,
    )  # fmt: skip


def test_stamped_pending_is_restamped_in_place() -> None:
    scan = _scan(12.5)
    want = restamped(scan, 12.503)
    before = {name: getattr(scan, name) for name in SCAN_FIELDS}
    got = _stamped_pending(scan, 12.503)
    assert got is scan
    assert got.received_s == 12.503 and type(got.received_s) is float
    for name in SCAN_FIELDS:
        if name != "received_s":
            assert getattr(got, name) is before[name], name  # nothing else touched
        assert getattr(got, name) is getattr(want, name) or getattr(got, name) == getattr(
            want, name
        ), name
    # still frozen to everyone else
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.received_s = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("offset_s", [-2e-6, 2e-6, -MATCH_TOLERANCE_S, MATCH_TOLERANCE_S])
def test_pending_paths_stamp_the_scan_taken(offset_s: float) -> None:
    scan_s = 35776.532258762
    # the inline path
    first, second = _scan(scan_s + offset_s), _scan(scan_s + 0.0133)
    fast: deque[Scan] = deque([first, second])
    got = _next_pending(fast, scan_s)
    assert got is first and got.received_s == scan_s
    assert list(fast) == [second] and second.received_s == scan_s + 0.0133
    # the general path (its own scans)
    old, first, second = _scan(scan_s - 1.0), _scan(scan_s + offset_s), _scan(scan_s + 0.0133)
    replayer = Replayer.__new__(Replayer)
    dec = _ScannerDecoder()
    dec.pending.extend([old, first, second])
    replayer._scanners = {"front": dec}
    result = ReplayResult()
    got = replayer._pending_scan("front", scan_s, result)
    assert got is first and got.received_s == scan_s and result.scans_unmatched == 1
    assert list(dec.pending) == [second] and second.received_s == scan_s + 0.0133
    assert old.received_s == scan_s - 1.0  # an unmatched one is left as it was


def test_a_scan_too_far_is_left_unstamped() -> None:
    scan_s = 100.0
    far = _scan(scan_s + 0.0051)
    fast: deque[Scan] = deque([far])
    assert _next_pending(fast, scan_s) is None
    assert list(fast) == [far] and far.received_s == scan_s + 0.0051
