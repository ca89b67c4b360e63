"""Replay's restamp of a scan (the live daemon's time on a recorded chunk's scan) is
dataclasses.replace's, field for field."""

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
    restamped,
)
from drivers.lms2xx.scan import Scan


def test_scan_fields_are_the_ones_restamped_copies() -> None:
    # a field added to Scan must be copied by restamped too: this fails until it is
    assert tuple(f.name for f in dataclasses.fields(Scan)) == SCAN_FIELDS


def test_restamped_is_replace() -> None:
    scan = Scan(
        np.array([1.0, np.nan]), np.array([0, 1], np.uint8), np.array([0.0, 0.5]), "cm", 7,
        12.5, partial_scan=2, interlaced=True, scan_index=9, telegram_index=11,
    )  # fmt: skip
    new = restamped(scan, 12.503)
    want = dataclasses.replace(scan, received_s=12.503)
    for name in SCAN_FIELDS:
        assert getattr(new, name) is getattr(want, name) or getattr(new, name) == getattr(
            want, name
        ), name
    assert new.received_s == 12.503 and scan.received_s == 12.5
    assert new.ranges_m is scan.ranges_m  # the arrays shared, as replace shares them


def _scan_at(t: float) -> Scan:
    return Scan(np.zeros(2), np.zeros(2, np.uint8), np.zeros(2), "mm", 0, t)


@pytest.mark.parametrize(
    "offset_s",
    [0.0, -2e-6, 2e-6, -MATCH_TOLERANCE_S, MATCH_TOLERANCE_S, -0.0051, 0.0051, -1.0, 1.0],
)
def test_next_pending_is_what_pending_scan_takes(offset_s: float) -> None:
    scan_s = 35776.532258762
    queued = [_scan_at(scan_s + offset_s), _scan_at(scan_s + 0.0133)]
    fast: deque[Scan] = deque(queued)
    got = _next_pending(fast, scan_s)
    # the general path on the same queue
    replayer = Replayer.__new__(Replayer)
    dec = _ScannerDecoder()
    dec.pending.extend(queued)
    replayer._scanners = {"front": dec}
    result = ReplayResult()
    want = replayer._pending_scan("front", scan_s, result)
    if got is None:  # declined: nothing taken, the general path decides
        assert list(fast) == queued
        return
    assert want is not None and result.scans_unmatched == 0
    assert got == want and got.received_s == scan_s
    assert list(fast) == list(dec.pending)
