"""The batch /poses reader gives, payload by payload, what pose_from_json gives (or declines)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.errors import RecordingError
from companion.recording.recorder import pose_from_json, pose_json, poses_from_json
from companion.types import PoseSample

_ANY_FLOAT = st.floats(allow_nan=False, allow_infinity=False, width=64)


def _same(a: PoseSample, b: PoseSample) -> bool:
    return (
        a.time_s == b.time_s
        and (a.roll_rad, a.pitch_rad, a.yaw_rad) == (b.roll_rad, b.pitch_rad, b.yaw_rad)
        and a.position_ned_m.shape == b.position_ned_m.shape == (3,)
        and a.velocity_ned_m_s.shape == b.velocity_ned_m_s.shape == (3,)
        and a.position_ned_m.dtype == b.position_ned_m.dtype == np.float64
        and bool(np.array_equal(a.position_ned_m, b.position_ned_m, equal_nan=True))
        and bool(np.array_equal(a.velocity_ned_m_s, b.velocity_ned_m_s, equal_nan=True))
        # the sign of a zero is part of the value
        and bool(np.array_equal(np.signbit(a.position_ned_m), np.signbit(b.position_ned_m)))
        and bool(np.array_equal(np.signbit(a.velocity_ned_m_s), np.signbit(b.velocity_ned_m_s)))
        and str(a.time_s) == str(b.time_s)
        and str(a.roll_rad) == str(b.roll_rad)
    )


def _check(payloads: list[bytes]) -> list[PoseSample | None]:
    """Every taken payload gives pose_from_json's sample; a declined one is left to it."""
    got = poses_from_json(payloads)
    assert len(got) == len(payloads)
    for p, sample in zip(payloads, got, strict=True):
        if sample is not None:
            assert _same(sample, pose_from_json(p)), p
    return got


def _payload(v: list[float]) -> bytes:
    sample = PoseSample(v[0], np.array(v[1:4]), np.array(v[4:7]), v[7], v[8], v[9])
    return pose_json(sample)


@given(st.lists(st.lists(_ANY_FLOAT, min_size=10, max_size=10), min_size=0, max_size=20))
def test_the_recorders_own_payloads_are_all_taken(rows: list[list[float]]) -> None:
    payloads = [_payload(v) for v in rows]
    got = _check(payloads)
    assert all(s is not None for s in got)


_ODD = [
    b'{"time_s":1,"position_ned_m":[0,-0,2],"velocity_ned_m_s":[1,2,3],'
    b'"roll_rad":0,"pitch_rad":-0,"yaw_rad":true}',  # integers and a bool: as json reads them
    b' {"time_s":1.0,"position_ned_m":[0.0,0.0,0.0],"velocity_ned_m_s":[0.0,0.0,0.0],'
    b'"roll_rad":0.0,"pitch_rad":0.0,"yaw_rad":0.0}',  # leading space: declined, still valid
    b'{"yaw_rad":0.5,"pitch_rad":0.25,"roll_rad":-0.0,"time_s":2.5,"extra":[1],'
    b'"velocity_ned_m_s":[1e-3,2E+2,3.5],"position_ned_m":[-1.0,NaN,1e300]}',  # any order
    b'{"time_s":1.0,"position_ned_m":[[0.0,0.0,0.0]],"velocity_ned_m_s":[0.0,0.0,0.0],'
    b'"roll_rad":0.0,"pitch_rad":0.0,"yaw_rad":0.0}',  # nested: pose_from_record's reshape
]
_BAD = [
    b'{"time_s":1.0}',
    b'{"time_s":"1.0","position_ned_m":[0.0,0.0,0.0],"velocity_ned_m_s":[0.0,0.0,0.0],'
    b'"roll_rad":0.0,"pitch_rad":0.0,"yaw_rad":0.0}',
    b'{"time_s":1.0,"position_ned_m":[0.0,0.0],"velocity_ned_m_s":[0.0,0.0,0.0,0.0],'
    b'"roll_rad":0.0,"pitch_rad":0.0,"yaw_rad":0.0}',
    b'{"time_s":1.0,"position_ned_m":[0.0,0.0,null],"velocity_ned_m_s":[0.0,0.0,0.0],'
    b'"roll_rad":0.0,"pitch_rad":0.0,"yaw_rad":0.0}',
    b"[1.0,2.0]",
    b"",
    b'{"time_s":1.0',  # the start of an object whose end is in the next payload
    b'"position_ned_m":[0.0,0.0,0.0],"velocity_ned_m_s":[0.0,0.0,0.0],'
    b'"roll_rad":0.0,"pitch_rad":0.0,"yaw_rad":0.0}',
    '{"time_s":1.0,"position_ned_m":[0.0,0.0,0.0],"velocity_ned_m_s":[0.0,0.0,0.0],'
    '"roll_rad":0.0,"pitch_rad":0.0,"yaw_rad":0.0,"note":"\u00e9"}'.encode(),
    b'{"time_s":1.0} {"time_s":2.0}',
]


def test_other_layouts_are_left_to_pose_from_json() -> None:
    # valid JSON in another layout than pose_json's (which every selfprotect recording holds):
    # declined by the batch, read by pose_from_json at its turn as json reads it
    good = [_payload([float(i)] * 10) for i in range(3)]
    got = _check(_ODD + good)
    assert got[: len(_ODD)] == [None] * len(_ODD)
    assert all(s is not None for s in got[len(_ODD) :])
    first = pose_from_json(_ODD[0])
    assert first.roll_rad == 0.0 and first.yaw_rad == 1.0
    assert np.isnan(pose_from_json(_ODD[2]).position_ned_m[1])


@pytest.mark.parametrize("bad", range(len(_BAD)))
def test_malformed_payloads_are_declined_and_the_others_kept(bad: int) -> None:
    good = [_payload([float(i), 1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 0.1, 0.2, 0.3]) for i in range(4)]
    payloads = [*good[:2], _BAD[bad], *good[2:]]
    got = _check(payloads)
    assert got[2] is None  # pose_from_json decides: it reads or raises
    assert all(got[i] is not None for i in (0, 1, 3, 4))  # (a non-ASCII one too)


def test_declined_payloads_are_pose_from_jsons_to_read_or_refuse() -> None:
    # a time as a string (float() reads it) and a null (numpy reads NaN): array('d') refuses
    # both, so they are declined, and pose_from_json reads them as before
    assert pose_from_json(_BAD[1]).time_s == 1.0
    assert np.isnan(pose_from_json(_BAD[3]).position_ned_m[2])
    assert pose_from_json(_BAD[8]).time_s == 1.0  # non-ASCII: declined, read one by one
    for bad in (_BAD[0], _BAD[2], _BAD[4]):
        with pytest.raises(RecordingError):
            pose_from_json(bad)
    for bad in (_BAD[5], _BAD[6], _BAD[7], _BAD[9]):  # (not JSON: one clear error too)
        with pytest.raises(RecordingError, match="a /poses record that is not JSON"):
            pose_from_json(bad)


def test_samples_are_separate_rows() -> None:
    payloads = [_payload([float(i + j) for j in range(10)]) for i in range(3)]
    got = poses_from_json(payloads)
    for i, s in enumerate(got):
        assert s is not None
        assert s.position_ned_m.tolist() == [i + 1.0, i + 2.0, i + 3.0]
        assert s.velocity_ned_m_s.tolist() == [i + 4.0, i + 5.0, i + 6.0]
        assert s.position_ned_m.flags.c_contiguous and s.velocity_ned_m_s.flags.c_contiguous
    assert poses_from_json([]) == []
