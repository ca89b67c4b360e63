"""jsonnum.decimal_to_double (w * 10**q correctly rounded, the /poses reader's way with the 17
digits of a float's repr) against ``float`` of the decimal, bit for bit: random reprs, random
digit strings, exact ties and the edges of its range; where it declines (NaN), the reader falls
back to ``float``; and poses_from_json of payloads with such numbers is pose_from_json's."""

from __future__ import annotations

import json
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
from companion.recording.recorder import pose_from_json, pose_json, poses_from_json
from companion.types import PoseSample


def _many_py(w: NDArray[np.int64], q: NDArray[np.int64], out: NDArray[np.float64]) -> None:
    for i in range(w.shape[0]):
        out[i] = decimal_to_double(w[i], q[i])


# (compiled here, for this test: the function is inlined into the readers' kernels)
_many = cast(
    Callable[[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]], None],
    numba.njit(_many_py),
)


def _check(ws: list[int], qs: list[int]) -> int:
    """Every answer is float()'s; returns how many were declined."""
    out = np.empty(len(ws))
    _many(np.array(ws, np.int64), np.array(qs, np.int64), out)
    declined = 0
    for w, q, got in zip(ws, qs, out.tolist(), strict=True):
        if math.isnan(got):
            declined += 1
            continue
        want = float(f"{w}e{q}")
        assert got == want and math.copysign(1.0, got) == 1.0, (w, q, got, want)
    return declined


def _digits(text: str) -> tuple[int, int]:
    """A positive float's repr as (w, q): w * 10**q."""
    body, _, exp = text.partition("e")
    whole, _, frac = body.partition(".")
    return int(whole + frac), int(exp or "0") - len(frac)


def test_random_reprs_are_floats() -> None:
    rng = random.Random(10)
    ws: list[int] = []
    qs: list[int] = []
    while len(ws) < 50_000:
        x = rng.uniform(0.0, 1.0) * 10.0 ** rng.randint(-25, 25)
        w, q = _digits(repr(x))
        if 0 < w < 10**18 and -_Q_MAX <= q <= _Q_MAX:
            ws.append(w)
            qs.append(q)
    # (only exact ties may be declined: a repr of a random double is next to none)
    assert _check(ws, qs) < len(ws) // 100


def test_random_digit_strings_are_floats() -> None:
    rng = random.Random(11)
    ws = [rng.randint(1, 10 ** rng.randint(1, 18) - 1) for _ in range(50_000)]
    qs = [rng.randint(-_Q_MAX, _Q_MAX) for _ in ws]
    _check(ws, qs)


def test_exact_ties_and_neighbours() -> None:
    """(2m + 1) * 2**(e - 1), halfway between two doubles, and the decimals just around it:
    a tie is declined or rounded to even, never the other way."""
    rng = random.Random(12)
    ws: list[int] = []
    qs: list[int] = []
    for _ in range(20_000):
        m, e = rng.randint(2**52, 2**53 - 1), rng.randint(-8, 12)
        num, den = (2 * m + 1) << max(e - 1, 0), 1 << max(1 - e, 0)
        k = den.bit_length() - 1  # num / 2**k = num * 5**k / 10**k
        w, q = num * 5**k, -k
        while w % 10 == 0:
            w, q = w // 10, q + 1
        for dw in (-1, 0, 1):
            if 0 < w + dw < 10**18 and -_Q_MAX <= q <= _Q_MAX:
                ws.append(w + dw)
                qs.append(q)
    assert ws
    _check(ws, qs)


def test_the_edges_of_its_range() -> None:
    ws = [1, 9, 2**53 - 1, 2**53, 2**53 + 1, 2**62, 10**18 - 1, 2**63 - 1, 123456789012345678]
    for q in (-_Q_MAX, -_Q_MAX + 1, -23, -22, -1, 0, 1, 22, 23, _Q_MAX):
        _check(ws, [q] * len(ws))
    out = np.empty(4)
    _many(np.array([0, -5, 7, 7]), np.array([0, 0, _Q_MAX + 1, -_Q_MAX - 1]), out)
    assert np.isnan(out).all()  # outside its range: declined


FLOATS = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.lists(FLOATS, min_size=10, max_size=10), min_size=1, max_size=8))
def test_poses_with_long_digits_read_as_float_reads_them(rows: list[list[float]]) -> None:
    payloads = [
        pose_json(PoseSample(r[0], np.array(r[1:4]), np.array(r[4:7]), r[7], r[8], r[9]))
        for r in rows
    ]
    batch = poses_from_json(payloads)
    for payload, got in zip(payloads, batch, strict=True):
        want = pose_from_json(payload)
        assert got is not None
        for name in ("time_s", "roll_rad", "pitch_rad", "yaw_rad"):
            a, b = getattr(got, name), getattr(want, name)
            assert a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
        assert got.position_ned_m.tobytes() == want.position_ned_m.tobytes()
        assert got.velocity_ned_m_s.tobytes() == want.velocity_ned_m_s.tobytes()
        assert json.loads(payload)["time_s"] == got.time_s


# The review's adversarial cases (session 15): Adversarial review of jsonnum.decimal_to_double
# (round 10) against ``float``, bit for bit: near-halfway decimals cut to 17-19 digits and their
# neighbours, w near 2**63, powers of ten and their neighbours at every q in +-40 (its range:
# 1e-40 .. 9.2e58, so neither DBL_MAX nor the subnormals are reached), and the /poses batch reader
# (poses_from_json) against pose_from_json on payloads whose numbers are written by hand in JSON's
# whole grammar.


def _check_pairs(pairs: list[tuple[int, int]]) -> tuple[int, int]:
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
    checked, declined = _check_pairs(pairs)
    assert checked > 80_000
    # (the 17-19 digit cuts are within 1e-17 relative of a tie: some declined, most not)
    assert declined < checked // 4


def test_w_near_2_to_the_63_and_powers_of_ten() -> None:
    pairs = [(2**63 - k, q) for k in range(1, 400) for q in range(-_Q_MAX, _Q_MAX + 1)]
    for e in range(19):
        for k in (-3, -1, 0, 1, 3):
            pairs += [(10**e + k, q) for q in range(-_Q_MAX, _Q_MAX + 1)]
    pairs += [(2**e + k, q) for e in range(50, 63) for k in (-1, 0, 1) for q in (-40, 0, 40)]
    checked, _ = _check_pairs(pairs)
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
    checked, declined = _check_pairs(pairs)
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
