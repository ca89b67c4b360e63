"""The encoder decoder on a frame's fields (replay's path) equals its can.Message path (live).

Both go through the same checks and counters; the tilt history's newest sample (kept as Python
floats for the jump test) is what its ring holds.
"""

from __future__ import annotations

import can
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.encoder.frame import EncoderDecoder, EncoderFrameFormat, TiltSample, encode_tilt
from drivers.encoder.history import TiltHistory, TiltHistoryConfig

_FORMATS = [
    EncoderFrameFormat(),
    EncoderFrameFormat(
        arbitration_id=0x1ABCDEF,
        is_extended_id=True,
        offset_byte=2,
        bits=32,
        signed=False,
        byte_order="big",
        counter_byte=0,
        dlc=6,
        scale_deg_per_count=0.001,
        zero_offset_counts=1000,
    ),
    EncoderFrameFormat(offset_byte=1, counter_byte=4, dlc=5, scale_deg_per_count=-0.02),
]

_frame = st.tuples(
    st.sampled_from([0x181, 0x182, 0x1ABCDEF]),
    st.booleans(),
    st.binary(max_size=8),
)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(range(len(_FORMATS))), st.lists(_frame, max_size=30))
def test_decode_frame_equals_decode_of_the_message(
    which: int, frames: list[tuple[int, bool, bytes]]
) -> None:
    fmt = _FORMATS[which]
    live, replay = EncoderDecoder(fmt), EncoderDecoder(fmt)
    for i, (arb, ext, data) in enumerate(frames):
        if ext is False and arb > 0x7FF:
            arb &= 0x7FF
        msg = can.Message(arbitration_id=arb, is_extended_id=ext, data=data)
        a = live.decode(msg, 0.01 * i)
        b = replay.decode_frame(arb, ext, data, 0.01 * i)  # never raises on bad bytes
        assert a == b
    assert live.counters == replay.counters


def test_decode_frame_reads_what_encode_tilt_wrote() -> None:
    fmt = _FORMATS[1]
    dec = EncoderDecoder(fmt)
    # unsigned counts with the zero at 1000 (-1 deg the lowest tilt it can carry)
    for k, tilt_deg in enumerate([-0.75, 0.0, 12.5]):
        msg = encode_tilt(tilt_deg, fmt, counter=k)
        sample = dec.decode_frame(msg.arbitration_id, msg.is_extended_id, bytes(msg.data), 1.0)
        assert sample is not None and sample.counter == k
        assert abs(np.degrees(sample.tilt_rad) - tilt_deg) < 1e-9
    assert dec.counters.decoded == 3 and dec.counters.lost_frames == 0


def test_error_and_remote_frames_are_counted_not_decoded() -> None:
    fmt = EncoderFrameFormat()
    dec = EncoderDecoder(fmt)
    good = encode_tilt(1.0, fmt)
    err = can.Message(
        arbitration_id=fmt.arbitration_id, data=good.data, is_error_frame=True, is_extended_id=False
    )
    rem = can.Message(
        arbitration_id=fmt.arbitration_id, is_remote_frame=True, dlc=8, is_extended_id=False
    )
    other = can.Message(
        arbitration_id=0x7FF, data=good.data, is_error_frame=True, is_extended_id=False
    )
    assert dec.decode(err, 0.0) is None and dec.decode(rem, 0.0) is None
    assert dec.decode(other, 0.0) is None
    assert dec.counters.error_frames == 2 and dec.counters.other_ids == 1
    assert dec.decode(good, 0.0) is not None and dec.counters.decoded == 1


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-1.0, 1.0), st.floats(-0.5, 0.5, allow_subnormal=False)),
        min_size=1,
        max_size=40,
    )
)
def test_history_last_is_what_the_ring_holds(steps: list[tuple[float, float]]) -> None:
    h = TiltHistory(TiltHistoryConfig(capacity=8))
    t = 0.0
    for dt, tilt in steps:
        t += dt  # negative steps: out of order, dropped
        h.add(TiltSample(t, tilt))
        t_ring, v_ring = h._ordered()
        assert h.last == (float(t_ring[-1]), float(v_ring[-1]))
    assert len(h) == min(8, len(h._ordered()[0]))
