"""Faults on the wire the link must survive: forged or garbled signed frames, stray start
markers and corrupt lengths inside a datagram, a heartbeat from system 0, and telemetry that
arrives out of order or held back (the reviewers' reproductions, as tests)."""

from __future__ import annotations

import logging
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.autopilot.codec import MavlinkCodec, SigningSetup, mcrf4xx_crc, signing_timestamp
from companion.autopilot.session import (
    REFUSAL_LOG_INTERVAL_S,
    MavlinkSession,
)
from companion.autopilot.settings import LinkSettings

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
