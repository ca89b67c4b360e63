"""Faults on the wire the link must survive: forged or garbled signed frames, stray start
markers and corrupt lengths inside a datagram, a heartbeat from system 0, and telemetry that
arrives out of order or held back (the reviewers' reproductions, as tests)."""

from __future__ import annotations

import logging
import time
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.autopilot.codec import MavlinkCodec, SigningSetup, mcrf4xx_crc, signing_timestamp
from companion.autopilot.session import (
    HANDLED_MESSAGE_IDS,
    MSG_ID_ATTITUDE,
    MSG_ID_LOCAL_POSITION_NED,
    REFUSAL_LOG_INTERVAL_S,
    MavlinkSession,
)
from companion.autopilot.settings import LinkSettings
from companion.autopilot.telemetry_time import (
    CLOCK_DRIFT_ALLOWANCE,
    LATE_BOUND_S,
    RESTART_JUMP_S,
    TelemetryTimes,
)
from companion.daemon.health import HealthLimits, HealthSupervisor

KEY = bytes(range(32))
PX4_MISSION = (4 << 16) | (4 << 24)

# A HEARTBEAT from 1/1 with the signed flag set, a good CRC and the largest signing timestamp
# (0xFFFFFFFFFFFF), its signature zeros: anyone can make it, no key needed.
FORGED_SIGNED_HEARTBEAT = (
    b"\xfd\t\x01\x00\x00\x01\x01\x00\x00\x00\x00\x00\x00\x00\x02\x0c\x00\x04\x03QE\x00"
    b"\xff\xff\xff\xff\xff\xff\x00\x00\x00\x00\x00\x00"
)
HEARTBEAT = b"\xfd\t\x00\x00\x00\x01\x01\x00\x00\x00\x00\x00\x00\x00\x02\x0c\x00\x04\x03\xb6\xbd"


def _heartbeat_msg() -> Any:
    return mavlink.MAVLink_heartbeat_message(2, 12, 129, PX4_MISSION, 4, 3)


def _signer(key: bytes = KEY, system_id: int = 1) -> Any:
    mav: Any = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = signing_timestamp(time.time())
    return mav


def _pack(mav: Any, msg: Any) -> bytes:
    frame = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return frame


def _strict_session(*, datagrams: bool) -> MavlinkSession:
    signing = SigningSetup(KEY, time.time(), require_signed=True)
    return MavlinkSession(LinkSettings(), now_s=0.0, signing=signing, datagrams=datagrams)


# -- 1. signing: a frame without the key never changes the signing state -----------------------
def test_the_forged_frame_is_what_it_claims_to_be() -> None:
    body = FORGED_SIGNED_HEARTBEAT[:19]
    crc = mcrf4xx_crc(body[1:] + bytes((mavlink.MAVLink_heartbeat_message.crc_extra,)))
    assert FORGED_SIGNED_HEARTBEAT[19:21] == crc.to_bytes(2, "little")
    assert FORGED_SIGNED_HEARTBEAT[2] & 0x01 and FORGED_SIGNED_HEARTBEAT[22:28] == b"\xff" * 6


@pytest.mark.parametrize("datagrams", [True, False])
def test_a_forged_signed_frame_does_not_lock_the_autopilot_out(datagrams: bool) -> None:
    sess = _strict_session(datagrams=datagrams)
    ap = _signer()
    sess.receive_data(FORGED_SIGNED_HEARTBEAT, 0.5)
    assert sess.state is None and sess.codec.rejected_count == 1
    for k in range(5):
        sess.receive_data(_pack(ap, _heartbeat_msg()), 1.0 + 0.1 * k)
    assert sess.autopilot_heartbeats == 5 and sess.codec.rejected_count == 1
    assert sess.healthy(1.5)


@pytest.mark.parametrize("datagrams", [True, False])
def test_a_garbled_signature_timestamp_does_not_lock_the_autopilot_out(datagrams: bool) -> None:
    sess = _strict_session(datagrams=datagrams)
    ap = _signer()
    sess.receive_data(_pack(ap, _heartbeat_msg()), 1.0)
    garbled = bytearray(_pack(ap, _heartbeat_msg()))
    garbled[-7] ^= 0x80  # the timestamp's top byte: outside the CRC, inside the signature
    sess.receive_data(bytes(garbled), 1.1)
    for k in range(3):
        sess.receive_data(_pack(ap, _heartbeat_msg()), 1.2 + 0.1 * k)
    assert sess.autopilot_heartbeats == 4 and sess.codec.rejected_count == 1


def test_replayed_and_wrong_key_frames_are_still_refused() -> None:
    sess = _strict_session(datagrams=True)
    ap = _signer()
    first = _pack(ap, _heartbeat_msg())
    sess.receive_data(FORGED_SIGNED_HEARTBEAT, 0.9)
    sess.receive_data(first, 1.0)
    sess.receive_data(_pack(ap, _heartbeat_msg()), 1.1)
    assert sess.autopilot_heartbeats == 2
    sess.receive_data(first, 1.2)  # a genuine frame again: its timestamp is old now
    assert sess.autopilot_heartbeats == 2
    assert "old timestamp" in sess.codec.last_refusal
    intruder = _signer(key=bytes(32))
    sess.receive_data(_pack(intruder, _heartbeat_msg()), 1.3)
    assert sess.autopilot_heartbeats == 2
    assert "bad signature" in sess.codec.last_refusal
    sess.receive_data(HEARTBEAT, 1.4)  # unsigned, where signing is required
    assert sess.autopilot_heartbeats == 2 and "unsigned" in sess.codec.last_refusal
    assert sess.codec.rejected_count == 4
    sess.receive_data(_pack(ap, _heartbeat_msg()), 1.5)
    assert sess.autopilot_heartbeats == 3


def test_the_codec_verifies_before_it_stores_a_stream_timestamp() -> None:
    codec = MavlinkCodec(1, 196, SigningSetup(KEY, time.time(), require_signed=True))
    assert codec.feed(FORGED_SIGNED_HEARTBEAT) == []
    assert codec.mav.signing.stream_timestamps == {}
    ap = _signer()
    (msg,) = codec.feed(_pack(ap, _heartbeat_msg()))
    assert msg.get_type() == "HEARTBEAT" and len(codec.mav.signing.stream_timestamps) == 1


def test_refused_frames_are_warned_of_throttled(caplog: pytest.LogCaptureFixture) -> None:
    sess = _strict_session(datagrams=True)
    caplog.set_level(logging.WARNING, logger="companion.autopilot.session")
    for k in range(50):  # a flood: 50 frames in 5 s
        sess.receive_data(FORGED_SIGNED_HEARTBEAT, 0.1 * k)
    refusals = [r for r in caplog.records if "refused for their signature" in r.getMessage()]
    assert len(refusals) == 1 and "1 in all" in refusals[0].getMessage()
    sess.receive_data(FORGED_SIGNED_HEARTBEAT, REFUSAL_LOG_INTERVAL_S + 1.0)
    refusals = [r for r in caplog.records if "refused for their signature" in r.getMessage()]
    assert len(refusals) == 2 and "50 MAVLink frame(s)" in refusals[1].getMessage()
    assert "51 in all" in refusals[1].getMessage()


# -- 2. a datagram is whole: a false start never swallows the frames after it ------------------
@pytest.mark.parametrize("stray", [b"\xfd", b"\xfe", b"\xfd\x05", b"\xfe\xfd\xfe"])
def test_a_stray_start_marker_does_not_hide_the_heartbeat_behind_it(stray: bytes) -> None:
    sess = MavlinkSession(LinkSettings(), now_s=0.0, datagrams=True)
    sess.receive_data(stray + HEARTBEAT, 1.0)
    assert sess.autopilot_heartbeats == 1
    assert sess.codec.bad_count >= 1


def _sender() -> Any:
    return mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def test_a_corrupt_length_does_not_hide_the_frames_after_it() -> None:
    mav = _sender()
    att = bytearray(mavlink.MAVLink_attitude_message(1000, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))
    att[1] ^= 0x80  # length 28 -> 156: longer than what is left of the datagram
    lpn = mavlink.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0, 0, 0).pack(mav)
    sess = MavlinkSession(LinkSettings(), now_s=0.0, datagrams=True)
    sess.receive_data(bytes(att) + bytes(lpn) + HEARTBEAT, 1.0)
    assert sess.autopilot_heartbeats == 1


def _valid_frames() -> list[bytes]:
    mav = _sender()
    return [
        bytes(m.pack(mav))
        for m in (
            _heartbeat_msg(),
            mavlink.MAVLink_command_ack_message(511, 0, 0, 0, 1, 196),
            mavlink.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),
            mavlink.MAVLink_local_position_ned_message(10, 1.0, 2.0, -3.0, 0.1, 0.0, 0.0),
            mavlink.MAVLink_param_request_list_message(1, 196),
            mavlink.MAVLink_sys_status_message(0, 0, 0, 500, 12000, -1, 80, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_highres_imu_message(1, *([0.5] * 13), 0),
            mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),  # v1 below
        )
    ] + [bytes(_heartbeat_msg().pack(mav, force_mavlink1=True))]


_VALID = _valid_frames()

# Garbage rich in start markers and in bytes that look like lengths.
_GARBAGE = st.lists(
    st.one_of(st.sampled_from([0xFD, 0xFE, 0x00, 0x01, 0x09, 0x1C, 0xFF]), st.integers(0, 255)),
    min_size=1,
    max_size=40,
).map(bytes)
_PIECES = st.lists(
    st.one_of(st.sampled_from(range(len(_VALID))), _GARBAGE), min_size=1, max_size=10
)


def _assemble(pieces: list[int | bytes]) -> tuple[bytes, list[bytes]]:
    data = b"".join(_VALID[p] if isinstance(p, int) else p for p in pieces)
    frames = [_VALID[p] for p in pieces if isinstance(p, int)]
    return data, frames


def _decoded(msgs: list[Any]) -> list[bytes]:
    return [bytes(m.get_msgbuf()) for m in msgs]


@given(_PIECES, st.sampled_from([HANDLED_MESSAGE_IDS, None]))
def test_every_valid_frame_in_a_datagram_with_garbage_is_decoded(
    pieces: list[int | bytes], keep: frozenset[int] | None
) -> None:
    data, frames = _assemble(pieces)
    codec = MavlinkCodec(1, 196, keep_ids=keep)
    got = _decoded(codec.feed_datagram(data))
    want = [f for f in frames if keep is None or _msg_id(f) in keep]
    # in order (garbage may, rarely, make a message of its own: extra messages are allowed)
    it = iter(got)
    assert all(any(g == w for g in it) for w in want), (got, want)
    mav = codec.mav
    assert mav.buf_index == len(mav.buf)  # nothing held for the next datagram
    again = _decoded(codec.feed_datagram(_VALID[0]))
    assert again == [_VALID[0]]  # the next datagram is parsed from its start


@given(_PIECES)
def test_a_stream_with_garbage_still_yields_every_valid_frame(pieces: list[int | bytes]) -> None:
    # A stream (serial, TCP) may continue a frame in the next read: nothing is dropped at the
    # end of a read, and the frames a false start seemed to swallow come out once it fails.
    data, frames = _assemble(pieces)
    codec = MavlinkCodec(1, 196)
    half = len(data) // 2
    got = _decoded(codec.feed(data[:half]) + codec.feed(data[half:]))
    got += _decoded(codec.feed(HEARTBEAT * 14))  # longer than any frame: every false start fails
    it = iter(got)
    assert all(any(g == w for g in it) for w in frames), (got, frames)


def _msg_id(frame: bytes) -> int:
    if frame[0] == 0xFD:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    return frame[5]


# -- 3. system id 0 is never a vehicle ---------------------------------------------------------
def test_a_heartbeat_from_system_0_is_not_followed() -> None:
    zero = bytes(_heartbeat_msg().pack(mavlink.MAVLink(None, srcSystem=0, srcComponent=1)))
    sess = MavlinkSession(LinkSettings(), now_s=0.0, datagrams=True)
    sess.receive_data(zero, 1.0)
    assert sess.state is None and sess.autopilot_heartbeats == 0
    sess.receive_data(HEARTBEAT, 1.1)
    assert sess.state is not None and sess.state.system_id == 1
    sess.receive_data(zero, 1.2)
    assert sess.state.system_id == 1 and sess.autopilot_heartbeats == 1


# -- 4. telemetry by the autopilot's own time -------------------------------------------------
class _Vehicle:
    """Flies north at 2 m/s; its telemetry carries time_boot_ms."""

    def __init__(self) -> None:
        self.mav: Any = _sender()

    def heartbeat(self) -> bytes:
        return _pack(self.mav, _heartbeat_msg())

    def position(self, t_ms: int) -> bytes:
        x = 2.0 * t_ms / 1000.0
        msg = mavlink.MAVLink_local_position_ned_message(t_ms, x, 0.0, -10.0, 2.0, 0.0, 0.0)
        return _pack(self.mav, msg)

    def attitude(self, t_ms: int) -> bytes:
        return _pack(self.mav, mavlink.MAVLink_attitude_message(t_ms, 0, 0, 0.5, 0, 0, 0))


def _flying(until_s: float, dt: float = 0.02) -> tuple[MavlinkSession, _Vehicle, float]:
    sess = MavlinkSession(LinkSettings(), now_s=0.0, datagrams=True)
    v = _Vehicle()
    t = 0.0
    while t < until_s - 1e-9:
        ms = round(t * 1000)
        sess.receive_data(v.heartbeat() + v.position(ms) + v.attitude(ms), t + 0.002)
        t = round(t + dt, 6)
    return sess, v, t


def test_an_older_position_arriving_late_does_not_become_the_newest_pose() -> None:
    sess, v, t = _flying(5.0)
    newest = sess.poses.latest()
    assert newest is not None and newest.position_ned_m[0] == pytest.approx(2.0 * (t - 0.02))
    sess.receive_data(v.position(4000), t)  # a datagram from a second ago, reordered
    sess.receive_data(v.attitude(round(t * 1000)), t)
    latest = sess.poses.latest()
    assert latest is not None and latest.position_ned_m[0] == pytest.approx(2.0 * (t - 0.02))
    assert sess.stats.telemetry_out_of_order == 1
    sess.receive_data(v.attitude(round(t * 1000)), t + 0.001)  # duplicated
    assert sess.stats.telemetry_out_of_order == 2


def test_on_time_telemetry_keeps_its_arrival_time() -> None:
    sess, _, t = _flying(2.0)
    latest = sess.poses.latest()
    assert latest is not None and latest.time_s == pytest.approx(t - 0.02 + 0.002, abs=1e-12)
    assert sess.stats.telemetry_late == 0 and sess.stats.telemetry_out_of_order == 0


def test_an_autopilot_restart_starts_its_streams_again() -> None:
    sess, v, t = _flying(RESTART_JUMP_S + 2.0)
    # rebooted: time_boot_ms from 100 ms again
    sess.receive_data(v.heartbeat() + v.position(100) + v.attitude(100), t)
    latest = sess.poses.latest()
    assert latest is not None and latest.position_ned_m[0] == pytest.approx(0.2)
    assert latest.time_s == t  # on time on its new clock
    assert sess.telemetry_times.restarts == 2 and sess.stats.telemetry_out_of_order == 0


def test_a_held_back_backlog_is_stamped_with_its_age_and_is_not_fresh() -> None:
    # the reviewers' f3 (b): telemetry stalls for a second (heartbeats go on), then what was
    # held back arrives at once. Its poses are a second old: health must not call them fresh.
    sess, v, t = _flying(3.0)
    stall_start = t
    limits = HealthLimits()
    health = HealthSupervisor(limits, scanners=(), encoder=False)
    while t < 4.0:
        sess.receive_data(v.heartbeat(), t)
        t = round(t + 0.02, 6)
    backlog = b"".join(
        v.position(ms) + v.attitude(ms) for ms in range(round(stall_start * 1000), 3100, 20)
    )
    sess.receive_data(backlog, t)
    latest = sess.poses.latest()
    assert latest is not None
    # (its source time, the least delay seen, the bound, and the drift allowance over the
    # ~1 s since the last message on time)
    since_on_time_s = t - (stall_start - 0.02 + 0.002)
    assert latest.time_s <= 3.08 + 0.002 + LATE_BOUND_S + CLOCK_DRIFT_ALLOWANCE * since_on_time_s
    assert sess.stats.telemetry_late >= 8
    st = sess.state
    assert st is not None
    health.update(t, {}, latest.time_s, st.heartbeat_s)
    assert "attitude" in " ".join(health.problems)
    # fresh telemetry again: on time, stamped on arrival, healthy
    ms = round(t * 1000)
    sess.receive_data(v.heartbeat() + v.position(ms) + v.attitude(ms), t + 0.002)
    latest = sess.poses.latest()
    assert latest is not None and latest.time_s == t + 0.002
    health.update(t + 0.002, {}, latest.time_s, t + 0.002)
    assert health.ok


def test_clocks_at_slightly_different_rates_are_followed() -> None:
    # the autopilot's clock 500 ppm slow against ours, an hour of 50 Hz: never "late"
    times = TelemetryTimes()
    late = 0
    for k in range(180_000):
        boot_ms = 20 * k
        arrival_s = 100.0 + boot_ms * 1e-3 * (1 + 5e-4) + 0.003 * (k % 7) / 7
        stamp = times.stamp(MSG_ID_ATTITUDE, boot_ms, arrival_s)
        assert stamp is not None
        late += stamp < arrival_s
    assert late == 0


@pytest.mark.parametrize(("real_time_factor", "late"), [(0.92, False), (0.8, True)])
def test_a_simulated_autopilot_slower_than_real_time_is_followed(
    real_time_factor: float, late: bool
) -> None:
    # PX4 SITL in Gazebo often runs a little slower than the wall clock: its time_boot_ms
    # advances 0.92 s a second here. A minute of 50 Hz telemetry must not turn "late" (and
    # then stale); at 0.8 it does, and the service says stale attitude rather than guess.
    times = TelemetryTimes()
    flagged = 0
    for k in range(3000):
        arrival_s = 10.0 + 0.02 * k
        boot_ms = round(20 * k * real_time_factor)
        stamp = times.stamp(MSG_ID_ATTITUDE, boot_ms, arrival_s)
        assert stamp is not None
        flagged += stamp < arrival_s
    assert (flagged > 0) is late


def test_streams_are_ordered_separately() -> None:
    times = TelemetryTimes()
    assert times.stamp(MSG_ID_ATTITUDE, 1000, 1.0) == 1.0
    assert times.stamp(MSG_ID_LOCAL_POSITION_NED, 990, 1.0) == 1.0  # its own stream
    assert times.stamp(MSG_ID_ATTITUDE, 1000, 1.01) is None
    assert times.stamp(MSG_ID_LOCAL_POSITION_NED, 1010, 1.02) == 1.02
