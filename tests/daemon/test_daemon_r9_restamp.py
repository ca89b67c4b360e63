"""Replay's restamp of a scan (the live daemon's time on a recorded chunk's scan) is
dataclasses.replace's, field for field."""

from __future__ import annotations

import dataclasses

import numpy as np

from companion.recording.replay import SCAN_FIELDS, restamped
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
