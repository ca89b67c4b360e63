"""jsonnum.decimal_to_double (w * 10**q correctly rounded, the /poses reader's way with the 17
digits of a float's repr) against ``float`` of the decimal, bit for bit: random reprs, random
digit strings, exact ties and the edges of its range; where it declines (NaN), the reader falls
back to ``float``; and poses_from_json of payloads with such numbers is pose_from_json's."""

from __future__ import annotations

import json
import math
import random
from collections.abc import Callable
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
