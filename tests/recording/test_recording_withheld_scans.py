"""Replay withholds the scans the live link withholds (their status byte: error, fatal or
implausible values), on both of its decoding paths, so a replayed flight decides on the same
scans; the scans around them are kept."""

from __future__ import annotations

import numpy as np

from companion.recording.reader import RecordedMessage
from companion.recording.replay import _ScannerDecoder
from drivers.lms2xx.replies import encode_measured_values

STATUSES = [0x10, 0x47, 0x90, 0x13, 0x10, 0x14]  # good, withheld, used (pollution), ...
USED = [0x10, 0x90, 0x10]


def _frames() -> list[bytes]:
    return [
        encode_measured_values(np.full(361, 500 + i, np.uint16), unit="cm", status=status)
        for i, status in enumerate(STATUSES)
    ]


def test_whole_frames_read_ahead_are_withheld_like_live() -> None:
    dec = _ScannerDecoder()
    chunks = [RecordedMessage("/scanner/front/rx", 0.1 * i, f, "") for i, f in enumerate(_frames())]
    dec.read_ahead(chunks)
    scans = [s for m in chunks for s in dec.feed(m.data, m.time_s)]
    assert [s.status for s in scans] == USED
    assert [s.received_s for s in scans] == [0.0, 0.2, 0.4]


def test_split_chunks_through_the_codec_are_withheld_like_live() -> None:
    dec = _ScannerDecoder()  # nothing read ahead: every chunk goes through the codec
    scans = []
    for i, frame in enumerate(_frames()):
        scans += dec.feed(frame[:100], 0.1 * i)
        scans += dec.feed(frame[100:], 0.1 * i + 0.01)
    assert [s.status for s in scans] == USED
    assert [round(s.ranges_m[0] * 100) for s in scans] == [500, 502, 504]
