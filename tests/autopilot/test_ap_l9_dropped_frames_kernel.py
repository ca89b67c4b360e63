"""The compiled walk behind ``MavlinkCodec.dropped_frames`` against the Python walk it replaced
(written out here: the same frame-by-frame checks, the CRC by pymavlink's x25crc), on frames of
every kind: kept and dropped ids, v1, signed, ids outside the dialect, damaged and cut ones,
garbage, empty datagrams."""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.generator.mavcrc import x25crc

from companion.autopilot.codec import MavlinkCodec
from companion.autopilot.session import HANDLED_MESSAGE_IDS

_SENDER: Any = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
_V1: Any = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
_V1.WIRE_PROTOCOL_VERSION = "1.0"
_SIGNED: Any = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
_SIGNED.signing.secret_key = bytes(range(32))
_SIGNED.signing.sign_outgoing = True


def _unknown_id_frame() -> bytes:
    """A well-formed v2 frame of an id no dialect message has (60000)."""
    body = bytes([5, 0, 0, 7, 1, 1]) + (60000).to_bytes(3, "little") + b"\x01\x02\x03\x04\x05"
    crc: int = x25crc(body).crc
    return b"\xfd" + body + crc.to_bytes(2, "little")


_FRAMES = [
    _SENDER.heartbeat_encode(2, 12, 0, 0, 4).pack(_SENDER),
    _SENDER.attitude_encode(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(_SENDER),
    _SENDER.sys_status_encode(0, 0, 0, 500, 12000, -1, 80, 0, 0, 0, 0, 0, 0).pack(_SENDER),
    _SENDER.highres_imu_encode(1, *([0.5] * 13), 0).pack(_SENDER),
    _SENDER.extended_sys_state_encode(0, 2).pack(_SENDER),
    _SENDER.global_position_int_encode(1, 2, 3, 4, 5, 6, 7, 8, 9).pack(_SENDER),
    _V1.highres_imu_encode(1, *([0.5] * 13), 0).pack(_V1),
    _V1.sys_status_encode(0, 0, 0, 500, 12000, -1, 80, 0, 0, 0, 0, 0, 0).pack(_V1),
    _SIGNED.highres_imu_encode(1, *([0.5] * 13), 0).pack(_SIGNED),
    _unknown_id_frame(),
    b"\x00\x01garbage\xfd",
]
_MARKERS = (0xFD, 0xFE)


def _python_walk(datagrams: list[bytes], keep: frozenset[int]) -> list[int]:
    """The walk dropped_frames made before its kernel, one datagram at a time."""
    out = []
    for data in datagrams:
        n, i, frames = len(data), 0, 0
        while i + 10 <= n:
            marker = data[i]
            if marker == 0xFD:
                msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
                signed = data[i + 2] & 1
                total = data[i + 1] + 12 + (13 if signed else 0)
            elif marker == 0xFE:
                msg_id, signed, total = data[i + 5], 0, data[i + 1] + 8
            else:
                break
            end = i + total
            if end > n or (end < n and data[end] not in _MARKERS) or msg_id in keep:
                break
            cls = mavlink.mavlink_map.get(msg_id)
            if cls is None or signed:
                break
            crc = x25crc(data[i + 1 : end - 2])
            crc.accumulate(bytes([cls.crc_extra]))
            if crc.crc != data[end - 2] | (data[end - 1] << 8):
                break
            frames += 1
            i = end
        out.append(frames if i == n and frames else 0)
    return out


def _datagram(picks: list[int], damage: list[tuple[int, int]], cut: int) -> bytes:
    data = bytearray(b"".join(_FRAMES[i] for i in picks))
    for where, value in damage:
        if data:
            data[where % len(data)] = value
    return bytes(data[: len(data) - cut] if cut < len(data) else data)


_KEEPS = [HANDLED_MESSAGE_IDS, frozenset(), frozenset({0, 60000, 1 << 23}), frozenset(range(300))]


@settings(max_examples=400, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.lists(st.sampled_from(range(len(_FRAMES))), max_size=5),
            st.lists(st.tuples(st.integers(0, 400), st.integers(0, 255)), max_size=2),
            st.integers(0, 3),
        ),
        max_size=10,
    ),
    st.sampled_from(_KEEPS),
)
def test_the_kernel_walks_as_the_python_walk(
    datagrams: list[tuple[list[int], list[tuple[int, int]], int]], keep: frozenset[int]
) -> None:
    data = [_datagram(p, d, c) for p, d, c in datagrams]
    assert MavlinkCodec(1, 1, keep_ids=keep).dropped_frames(data) == _python_walk(data, keep)


def test_each_kind_of_frame() -> None:
    hb, att, _sys_status, imu, ess, gpi, v1_imu, v1_sys, signed, unknown, junk = _FRAMES
    data = [
        imu, imu + ess + gpi, v1_imu + v1_sys, imu + v1_imu, signed, imu + signed, unknown,
        imu + unknown, junk, imu + junk, hb, imu + hb, att, b"", imu[:-1], imu + b"\xfd",
        imu[:-1] + bytes([imu[-1] ^ 0x80]),
    ]  # fmt: skip
    got = MavlinkCodec(1, 1, keep_ids=HANDLED_MESSAGE_IDS).dropped_frames(data)
    assert got == _python_walk(data, HANDLED_MESSAGE_IDS)
    assert got == [1, 3, 2, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]
    # with nothing kept the heartbeat and the attitude are dropped too
    assert MavlinkCodec(1, 1, keep_ids=frozenset()).dropped_frames([hb + att]) == [2]
    assert MavlinkCodec(1, 1, keep_ids=None).dropped_frames([imu, imu]) == [0, 0]
    assert MavlinkCodec(1, 1, keep_ids=frozenset()).dropped_frames([]) == []
