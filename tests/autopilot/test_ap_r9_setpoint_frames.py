"""The setpoint frames with their constant parts packed once are frame_v2's of the packed
payload, for wrapped sequence numbers and times too, and with several links at once."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from companion.autopilot.session import (
    _SETPOINT_PAYLOAD,
    CRC_EXTRA_SET_POSITION_TARGET_LOCAL_NED,
    MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    encode_accel_setpoint_v2,
    frame_v2,
)
from companion.autopilot.setpoints import MAV_FRAME_LOCAL_NED, TYPE_MASK_ACCELERATION_ONLY

byte = st.integers(0, 255)


def _reference(
    accel: tuple[float, float, float], boot_ms: int, seq: int, tsys: int, tcomp: int,
    sys_id: int, comp_id: int,
) -> bytes:  # fmt: skip
    payload = _SETPOINT_PAYLOAD.pack(
        boot_ms & 0xFFFFFFFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *accel, 0.0, 0.0,
        TYPE_MASK_ACCELERATION_ONLY, tsys, tcomp, MAV_FRAME_LOCAL_NED,
    )  # fmt: skip
    return frame_v2(
        MSG_ID_SET_POSITION_TARGET_LOCAL_NED, CRC_EXTRA_SET_POSITION_TARGET_LOCAL_NED, payload,
        seq=seq, system_id=sys_id, component_id=comp_id,
    )  # fmt: skip


@settings(max_examples=300)
@given(
    st.tuples(st.floats(width=32), st.floats(width=32), st.floats(width=32)),
    st.integers(0, 2**40),
    st.integers(0, 5000),
    byte, byte, byte, byte,
)  # fmt: skip
def test_same_frame_as_frame_v2(
    accel: tuple[float, float, float], boot_ms: int, seq: int, tsys: int, tcomp: int,
    sys_id: int, comp_id: int,
) -> None:  # fmt: skip
    got = encode_accel_setpoint_v2(
        accel, time_boot_ms=boot_ms, target_system=tsys, target_component=tcomp, seq=seq,
        system_id=sys_id, component_id=comp_id,
    )  # fmt: skip
    assert got == _reference(accel, boot_ms, seq, tsys, tcomp, sys_id, comp_id)


def test_links_interleaved_keep_their_own_frames() -> None:
    # more sender/target pairs than the cache holds, in turn: each frame still its own
    for round_ in range(3):
        for k in range(20):
            a = (1.0 * k, -2.0, 0.5 * round_)
            got = encode_accel_setpoint_v2(
                a, time_boot_ms=1000 * k, target_system=k, target_component=1, seq=k + round_,
                system_id=1, component_id=190 + k,
            )  # fmt: skip
            assert got == _reference(a, 1000 * k, k + round_, k, 1, 1, 190 + k)
