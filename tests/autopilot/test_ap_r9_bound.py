"""bound_acceleration_xyz's clip by comparisons is min(max(v, -limit), limit), bit for bit."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.autopilot.setpoints import AccelLimits, bound_acceleration_xyz
from companion.errors import LocalUsageError

component = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, -0.0, 6.0, -6.0, 3.0, -3.0, 1e308, -1e308, 5e-324]),
)
limit = st.one_of(st.floats(1e-3, 100.0), st.sampled_from([6.0, 3.0, 100.0]))


def _plain(x: float, y: float, z: float, lim: AccelLimits) -> tuple[float, float, float]:
    x = min(max(x, -lim.north_max_m_s2), lim.north_max_m_s2)
    y = min(max(y, -lim.east_max_m_s2), lim.east_max_m_s2)
    z = min(max(z, -lim.down_max_m_s2), lim.down_max_m_s2)
    norm = math.sqrt(x * x + y * y + z * z)
    if norm > lim.norm_max_m_s2:
        s = lim.norm_max_m_s2 / norm
        x, y, z = x * s, y * s, z * s
    return (x, y, z)


def _bits(v: tuple[float, float, float]) -> bytes:
    return struct.pack("<3d", *v)


@settings(max_examples=500)
@given(component, component, component, limit, limit, limit, limit)
def test_same_bits_as_min_max(
    x: float, y: float, z: float, n: float, e: float, d: float, norm: float
) -> None:
    lim = AccelLimits(n, e, d, norm)
    assert _bits(bound_acceleration_xyz(x, y, z, lim)) == _bits(_plain(x, y, z, lim))


def test_signed_zero_and_exact_limits_kept() -> None:
    lim = AccelLimits()
    assert _bits(bound_acceleration_xyz(-0.0, 0.0, -0.0, lim)) == _bits((-0.0, 0.0, -0.0))
    assert bound_acceleration_xyz(6.0, 0.0, -3.0, lim) == _plain(6.0, 0.0, -3.0, lim)
    got = bound_acceleration_xyz(-7.0, 0.0, 9.0, lim)
    assert _bits(got) == _bits(_plain(-7.0, 0.0, 9.0, lim))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_still_refused(bad: float) -> None:
    with pytest.raises(LocalUsageError):
        bound_acceleration_xyz(0.0, bad, 0.0, AccelLimits())


def test_parameter_get_is_contains_then_getitem() -> None:
    from companion.autopilot.parameters import ParameterStore

    store = ParameterStore()
    for name in [*store.names(), "NO_SUCH", ""]:
        want = store[name] if name in store else None  # noqa: SIM401 (get is under test)
        assert store.get(name) == want
    assert store.get("SP_ENABLE") is not None
    assert store.set("SP_ENABLE", 0.0) is None and store.get("SP_ENABLE") == 0.0
