"""Adversarial review of jsonnum.decimal_to_double (round 10) against ``float``, bit for bit:
near-halfway decimals cut to 17-19 digits and their neighbours, w near 2**63, powers of ten
and their neighbours at every q in +-40 (its range: 1e-40 .. 9.2e58, so neither DBL_MAX nor
the subnormals are reached), and the /poses batch reader (poses_from_json) against
pose_from_json on payloads whose numbers are written by hand in JSON's whole grammar."""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from fractions import Fraction
from typing import cast

import numba
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from companion.recording.jsonnum import _Q_MAX, decimal_to_double
from companion.recording.recorder import pose_from_json, poses_from_json


def _many_py(w: NDArray[np.int64], q: NDArray[np.int64], out: NDArray[np.float64]) -> None:
    for i in range(w.shape[0]):
        out[i] = decimal_to_double(w[i], q[i])


_many = cast(
    Callable[[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]], None],
    numba.njit(_many_py),
)


def _check(pairs: list[tuple[int, int]]) -> tuple[int, int]:
    """Every answer float()'s (or declined, NaN); returns (checked, declined)."""
    pairs = [(w, q) for w, q in pairs if 0 < w < 2**63 and -_Q_MAX <= q <= _Q_MAX]
    out = np.empty(len(pairs))
    _many(np.array([p[0] for p in pairs], np.int64), np.array([p[1] for p in pairs]), out)
    declined = 0
    for (w, q), got in zip(pairs, out.tolist(), strict=True):
        if math.isnan(got):
            declined += 1
            continue
        want = float(f"{w}e{q}")
        assert got.hex() == want.hex(), (w, q, got, want)
    return len(pairs), declined


def _cut(x: Fraction, digits: int) -> tuple[int, int]:
    """x > 0 truncated to ``digits`` significant decimal digits, as (w, q)."""
    q = math.floor(math.log10(x)) - digits + 1
    w = math.floor(x / Fraction(10) ** q)
    while w >= 10**digits:
        w, q = w // 10, q + 1
    while w < 10 ** (digits - 1):
        q -= 1
        w = math.floor(x / Fraction(10) ** q)
    return w, q


def test_near_halfway_cut_to_17_to_19_digits() -> None:
    rng = random.Random(20)
    pairs: list[tuple[int, int]] = []
    for _ in range(6000):
        d = rng.uniform(1.0, 10.0) * 10.0 ** rng.randint(-38, 38)
        mid = (Fraction(d) + Fraction(math.nextafter(d, math.inf))) / 2  # (exactly halfway)
        for digits in (16, 17, 18, 19):
            w, q = _cut(mid, digits)
            pairs += [(w + k, q) for k in (-2, -1, 0, 1, 2)]
    checked, declined = _check(pairs)
    assert checked > 80_000
    # (the 17-19 digit cuts are within 1e-17 relative of a tie: some declined, most not)
    assert declined < checked // 4


def test_w_near_2_to_the_63_and_powers_of_ten() -> None:
    pairs = [(2**63 - k, q) for k in range(1, 400) for q in range(-_Q_MAX, _Q_MAX + 1)]
    for e in range(19):
        for k in (-3, -1, 0, 1, 3):
            pairs += [(10**e + k, q) for q in range(-_Q_MAX, _Q_MAX + 1)]
    pairs += [(2**e + k, q) for e in range(50, 63) for k in (-1, 0, 1) for q in (-40, 0, 40)]
    checked, _ = _check(pairs)
    assert checked > 35_000


def test_integers_beyond_a_doubles_precision_all_q() -> None:
    # the exact ties of an integer: (2m + 1) * 2**(e - 1) with e >= 1, then * 10**q
    rng = random.Random(21)
    pairs = []
    for _ in range(3000):
        e = rng.randint(1, 10)
        m = rng.randint(2**52, 2**53 - 1)
        w = (2 * m + 1) << (e - 1)
        if w < 2**63:
            pairs += [(w + k, q) for k in (-1, 0, 1) for q in (-40, -22, -1, 0, 1, 22, 40)]
    checked, declined = _check(pairs)
    assert checked > 10_000 and declined > 0  # (q = 0: exact ties, declined)


# JSON numbers as written by hand: any grammar the reader must take (or leave to float)
_DIGITS = st.text("0123456789", min_size=1, max_size=24)


@st.composite
def _number(draw: st.DrawFn) -> str:
    sign = draw(st.sampled_from(["", "-"]))
    whole = draw(st.sampled_from(["0", "1", "9"])) + draw(st.text("0123456789", max_size=20))
    if whole.startswith("0"):
        whole = "0"
    frac = draw(st.one_of(st.just(""), _DIGITS, st.just("0" * 30 + "1")))
    exp = draw(st.one_of(st.just(""), st.integers(-60, 60).map(str)))
    if not frac and not exp:
        frac = "0"  # (an int is read as an int by json: not what pose_json writes)
    text = sign + whole + ("." + frac if frac else "")
    if exp:
        text += draw(st.sampled_from(["e", "E"])) + draw(st.sampled_from(["", "+"])) + exp
        text = text.replace("+-", "-")
    return text


_LAYOUT = (
    '{"time_s":%s,"position_ned_m":[%s,%s,%s],"velocity_ned_m_s":[%s,%s,%s],'
    '"roll_rad":%s,"pitch_rad":%s,"yaw_rad":%s}'
)


@settings(max_examples=120, deadline=None)
@given(st.lists(st.lists(_number(), min_size=10, max_size=10), min_size=1, max_size=6))
def test_hand_written_poses_read_as_pose_from_json(rows: list[list[str]]) -> None:
    payloads = [(_LAYOUT % tuple(r)).encode() for r in rows]
    batch = poses_from_json(payloads)
    for payload, got in zip(payloads, batch, strict=True):
        want = pose_from_json(payload)
        if got is None:  # (declined: the caller reads it with pose_from_json)
            continue
        for name in ("time_s", "roll_rad", "pitch_rad", "yaw_rad"):
            a, b = getattr(got, name), getattr(want, name)
            assert a.hex() == b.hex(), (name, payload)
        assert got.position_ned_m.tobytes() == want.position_ned_m.tobytes(), payload
        assert got.velocity_ned_m_s.tobytes() == want.velocity_ned_m_s.tobytes(), payload


def test_hand_written_poses_are_taken() -> None:
    # (the property above holds for what the batch takes: it takes these)
    row = [
        "1.5",
        "-0.0",
        "0e5",
        "1E+2",
        "9007199254740993.0",
        "0.30000000000000004",
        "123456789012345678.9",
        "1.7976931348623157e308",
        "5e-324",
        "2.2250738585072014e-308",
    ]
    batch = poses_from_json([(_LAYOUT % tuple(row)).encode()])
    got, want = batch[0], pose_from_json((_LAYOUT % tuple(row)).encode())
    assert got is not None
    assert got.position_ned_m.tobytes() == want.position_ned_m.tobytes()
    assert got.velocity_ned_m_s.tobytes() == want.velocity_ned_m_s.tobytes()
    assert (got.roll_rad, got.pitch_rad, got.yaw_rad) == (
        want.roll_rad,
        want.pitch_rad,
        want.yaw_rad,
    )
    assert math.copysign(1.0, got.position_ned_m[0]) == -1.0
