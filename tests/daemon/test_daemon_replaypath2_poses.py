"""The compiled /poses layout check takes exactly pose_json's layout (``_POSE_RE``'s language)
and reads the numbers as the JSON decoder does, bit for bit."""

from __future__ import annotations

import json
import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.recording.recorder import (
    _POSE_JSON,
    _POSE_RE,
    pose_from_json,
    pose_from_record,
    poses_from_json,
)
from companion.types import PoseSample

_NUMBER_TOKENS = [
    "1.5", "-0.0", "0.0", "1e5", "1E+5", "2.5e-300", "4.9e-324", "1.7976931348623157e308",
    "1e400", "-1e-400", "0.30000000000000004", "123456789012345678901234567890.5",
    "1", "-0", "0", "01.5", "1.", ".5", "-.5", "1e", "1e+", "+1.0", "1_0.0", " 1.0", "1.0 ",
    "inf", "NaN", "-", "0x1p3", "1.5e3.5", "--1.0", "1.0e+-3", "\u0661.0", "",
    # around Clinger's fast path (2**53, 10**22) and what it leaves to float()
    "9007199254740992.0", "9007199254740993.0", "-9007199254740993e-5", "1e22", "1e23",
    "1.0e-22", "1e-23", "0.0000000000000000000000123", "123456789012345678.0", "0.0e999999",
    "5e-324", "2.2250738585072011e-308", "1.0000000000000002", "99999999999999999999e-2",
]  # fmt: skip


_TEXT_LAYOUT = _POSE_JSON.replace("%r", "%s")  # the layout around number texts as they are


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def _same_bits(a: PoseSample, b: PoseSample) -> None:
    assert _bits(a.time_s) == _bits(b.time_s)
    for name in ("roll_rad", "pitch_rad", "yaw_rad"):
        va, vb = getattr(a, name), getattr(b, name)
        assert type(va) is float and type(vb) is float and _bits(va) == _bits(vb), name
    for name in ("position_ned_m", "velocity_ned_m_s"):
        va, vb = getattr(a, name), getattr(b, name)
        assert va.dtype == vb.dtype == np.float64 and va.shape == vb.shape == (3,)
        assert va.tobytes() == vb.tobytes(), name


def _check(payloads: list[bytes]) -> list[PoseSample | None]:
    got = poses_from_json(payloads)
    assert len(got) == len(payloads)
    for p, sample in zip(payloads, got, strict=True):
        assert (sample is not None) == (_POSE_RE.fullmatch(p) is not None), p
        if sample is not None:
            _same_bits(sample, pose_from_json(p))
            _same_bits(sample, pose_from_record(json.loads(p)))
    return got


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.lists(st.sampled_from(_NUMBER_TOKENS), min_size=10, max_size=10),
        min_size=1,
        max_size=8,
    )
)
def test_taken_exactly_when_the_layout_and_number_grammar_hold(rows: list[list[str]]) -> None:
    payloads = [(_TEXT_LAYOUT % tuple(v)).encode() for v in rows]
    got = _check(payloads)
    grammar = [
        all(_POSE_RE.fullmatch((_TEXT_LAYOUT % ((x,) * 10)).encode()) for x in v) for v in rows
    ]
    assert [s is not None for s in got] == grammar


_FLOAT = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.lists(_FLOAT, min_size=10, max_size=10), min_size=1, max_size=12))
def test_every_float_reads_back_bit_for_bit(rows: list[list[float]]) -> None:
    payloads = [(_POSE_JSON % tuple(v)).encode() for v in rows]
    got = _check(payloads)
    for v, sample in zip(rows, got, strict=True):
        assert sample is not None
        assert _bits(sample.time_s) == _bits(v[0])
        assert sample.position_ned_m.tobytes() == np.array(v[1:4]).tobytes()


@settings(max_examples=150, deadline=None)
@given(
    values=st.lists(_FLOAT, min_size=10, max_size=10),
    edits=st.lists(
        st.tuples(
            st.integers(0, 400),
            st.sampled_from(["del", "ins", "set"]),
            st.binary(min_size=1, max_size=1),
        ),
        min_size=1,
        max_size=3,
    ),
)
def test_damaged_payloads_are_declined_or_read_as_json_reads_them(
    values: list[float], edits: list[tuple[int, str, bytes]]
) -> None:
    good = (_POSE_JSON % tuple(values)).encode()
    b = bytearray(good)
    for pos, op, byte in edits:
        pos = min(pos, len(b))
        if op == "del" and pos < len(b):
            del b[pos]
        elif op == "ins":
            b[pos:pos] = byte
        elif pos < len(b):
            b[pos] = byte[0]
    _check([good, bytes(b), good])


def test_nothing_and_nothing_taken() -> None:
    assert poses_from_json([]) == []
    assert poses_from_json([b"", b"{}", b"x"]) == [None, None, None]


_DECIMAL = st.builds(
    lambda sign, int_part, frac, exp: sign + int_part + frac + exp,
    st.sampled_from(["", "-"]),
    st.sampled_from(["0"]) | st.from_regex(r"[1-9][0-9]{0,21}", fullmatch=True),
    st.sampled_from([""]) | st.from_regex(r"\.[0-9]{1,25}", fullmatch=True),
    st.sampled_from([""]) | st.from_regex(r"[eE][-+]?[0-9]{1,3}", fullmatch=True),
).filter(lambda x: "." in x or "e" in x.lower())


# 100 examples of ten numbers each (1000 number texts; not 3000: from_regex is nearly all of
# the time): every digit count, exponent and sign class is drawn many times over (checked: a
# reader wrong only past 17 significant digits, or only at a 3-digit exponent, fails it).
@settings(max_examples=100, deadline=None)
@given(st.lists(_DECIMAL, min_size=10, max_size=10))
def test_any_json_float_reads_as_float_reads_it(tokens: list[str]) -> None:
    (sample,) = _check([(_TEXT_LAYOUT % tuple(tokens)).encode()])
    assert sample is not None
    assert _bits(sample.time_s) == _bits(float(tokens[0]))
    assert sample.velocity_ned_m_s.tobytes() == np.array([float(x) for x in tokens[4:7]]).tobytes()
    assert _bits(sample.yaw_rad) == _bits(float(tokens[9]))
