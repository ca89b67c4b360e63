"""Pure parts of the autopilot link: modes, bounds, OBSTACLE_DISTANCE bins, STATUSTEXT, params."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.autopilot.modes import (
    AutopilotKind,
    decode_mode,
    offboard_mode,
    px4_custom_mode,
    set_mode_params,
)
from companion.autopilot.obstacles import (
    BIN_COUNT,
    UNKNOWN_CM,
    obstacle_bins_from_bearings,
    obstacle_bins_from_points,
)
from companion.autopilot.parameters import ParameterStore, ParamSpec
from companion.autopilot.setpoints import (
    TYPE_MASK_ACCELERATION_ONLY,
    AccelLimits,
    bound_acceleration_ned_m_s2,
    setpoint_fields,
)
from companion.autopilot.statustext import Severity, join_chunks, status_chunks
from companion.errors import LocalUsageError

PX4 = AutopilotKind.PX4
APM = AutopilotKind.ARDUPILOT


def test_px4_mode_names_and_set_mode_params() -> None:
    mission = decode_mode(PX4, px4_custom_mode(4, 4))
    assert mission.name == "AUTO.MISSION"
    assert mission.set_mode_params() == (1.0, 4.0, 4.0)
    off = decode_mode(PX4, 0x00060000)
    assert off.name == "OFFBOARD" and off.is_offboard_control
    assert offboard_mode(PX4).set_mode_params() == (1.0, 6.0, 0.0)
    assert decode_mode(PX4, px4_custom_mode(3)).name == "POSCTL"
    assert not mission.is_offboard_control


def test_ardupilot_mode_names_and_set_mode_params() -> None:
    assert decode_mode(APM, 4).name == "GUIDED" and decode_mode(APM, 4).is_offboard_control
    assert decode_mode(APM, 3).name == "AUTO"
    assert set_mode_params(APM, 3) == (1.0, 3.0, 0.0)
    assert offboard_mode(APM).custom_mode == 4
    assert AutopilotKind.from_heartbeat(3) is APM and AutopilotKind.from_heartbeat(12) is PX4


def test_acceleration_is_bounded_per_axis_and_in_norm() -> None:
    lim = AccelLimits(north_max_m_s2=2.0, east_max_m_s2=2.0, down_max_m_s2=1.0, norm_max_m_s2=2.5)
    out = bound_acceleration_ned_m_s2([10.0, -10.0, 5.0], lim)
    assert abs(out[2]) <= 1.0
    assert np.linalg.norm(out) == pytest.approx(2.5)
    small = bound_acceleration_ned_m_s2([0.5, -0.2, 0.1], lim)
    np.testing.assert_allclose(small, [0.5, -0.2, 0.1])


@pytest.mark.parametrize("bad", [[math.nan, 0, 0], [0, math.inf, 0], [0, 0, -math.inf], [1, 2]])
def test_non_finite_or_malformed_acceleration_is_refused(bad: list[float]) -> None:
    with pytest.raises(LocalUsageError):
        bound_acceleration_ned_m_s2(bad, AccelLimits())


@pytest.mark.parametrize("limit", [0.0, -1.0, math.nan, math.inf, 100.5, 1e200])
def test_acceleration_limits_must_be_positive_and_sane(limit: float) -> None:
    # (1e200: the squares of a command clipped to it overflowed, and the norm bound scaled a
    # large command to zero)
    with pytest.raises(LocalUsageError, match="at most 100"):
        AccelLimits(6.0, 6.0, limit, 6.0)
    assert AccelLimits(100.0, 100.0, 100.0, 100.0).norm_max_m_s2 == 100.0


@given(st.lists(st.floats(-1e6, 1e6), min_size=3, max_size=3))
def test_bounded_acceleration_never_exceeds_limits(a: list[float]) -> None:
    lim = AccelLimits(3.0, 4.0, 2.0, 4.5)
    out = bound_acceleration_ned_m_s2(a, lim)
    assert abs(out[0]) <= 3.0 + 1e-9 and abs(out[1]) <= 4.0 + 1e-9 and abs(out[2]) <= 2.0 + 1e-9
    assert np.linalg.norm(out) <= 4.5 + 1e-9
    assert np.all(np.isfinite(out))


def test_setpoint_fields_use_local_ned_and_mask_3135() -> None:
    f = setpoint_fields(
        np.array([1.0, -2.0, 0.5]), time_boot_ms=5, target_system=1, target_component=1
    )
    assert f["coordinate_frame"] == 1 and f["type_mask"] == TYPE_MASK_ACCELERATION_ONLY == 3135
    assert (f["afx"], f["afy"], f["afz"]) == (1.0, -2.0, 0.5)
    assert not int(f["type_mask"]) & 512  # never FORCE_SET


def test_obstacle_bins_forward_scanner() -> None:
    # One return dead ahead at 7.5 m, one 45 deg right at 3 m, one 30 deg left at 12 m.
    od = obstacle_bins_from_bearings(
        np.deg2rad([0.0, 45.0, -30.0]),
        [7.5, 3.0, 12.0],
        fov_min_rad=-math.pi / 2,
        fov_max_rad=math.pi / 2,
        min_range_m=0.1,
        max_range_m=40.0,
    )
    d = od.distances_cm
    assert d.shape == (BIN_COUNT,) and d.dtype == np.uint16
    assert d[0] == 750 and d[9] == 300 and d[72 - 6] == 1200
    assert od.max_distance_cm == 4000 and od.min_distance_cm == 10
    assert d[1] == 4001  # in view, nothing there: max + 1
    assert d[36] == UNKNOWN_CM  # behind the vehicle: not seen
    assert d[18] == 4001 and d[54] == 4001  # +-90 deg: the edges of the 180 deg field
    assert d[19] == UNKNOWN_CM and d[53] == UNKNOWN_CM


def test_obstacle_bins_keep_the_nearest_and_ignore_invalid() -> None:
    od = obstacle_bins_from_bearings(
        np.deg2rad([10.0, 11.0, 9.0, 10.0, 10.0]),
        [5.0, 4.0, 6.0, math.nan, 0.01],
        fov_min_rad=-math.pi / 2,
        fov_max_rad=math.pi / 2,
        min_range_m=0.1,
        max_range_m=40.0,
    )
    assert od.distances_cm[2] == 400


def test_obstacle_bins_from_points_drop_high_points() -> None:
    pts = np.array([[5.0, 0.0, 0.0], [0.0, 3.0, -4.0], [2.0, -2.0, 0.2]])
    od = obstacle_bins_from_points(
        pts,
        fov_min_rad=-math.pi,
        fov_max_rad=math.pi,
        min_range_m=0.1,
        max_range_m=30.0,
        max_abs_height_m=1.0,
    )
    d = od.distances_cm
    assert d[0] == 500
    assert d[18] == 3001  # the point 4 m above at 90 deg right was dropped
    assert d[72 - 9] == int(math.hypot(2.0, 2.0) * 100)
    assert not np.any(d == UNKNOWN_CM)  # full circle in view


@given(st.lists(st.tuples(st.floats(-math.pi, math.pi), st.floats(0.0, 100.0)), max_size=60))
def test_obstacle_bins_properties(returns: list[tuple[float, float]]) -> None:
    b = np.array([r[0] for r in returns]) if returns else np.zeros(0)
    r = np.array([r[1] for r in returns]) if returns else np.zeros(0)
    od = obstacle_bins_from_bearings(
        b,
        r,
        fov_min_rad=-math.pi / 2,
        fov_max_rad=math.pi / 2,
        min_range_m=0.5,
        max_range_m=50.0,
    )
    d = od.distances_cm.astype(int)
    seen = d != UNKNOWN_CM
    assert np.all(d[seen] <= 5001)
    valid = (r >= 0.5) & (r <= 50.0)
    if np.any(valid):
        assert d[seen].min() <= int(np.floor(r[valid].min() * 100))


def test_statustext_short_and_chunked() -> None:
    one = status_chunks("Self-protection ACTIVE", Severity.CRITICAL, 7)
    assert len(one) == 1 and one[0].id == 0 and one[0].severity == 2
    text = "x" * 50 + "y" * 50 + "tail"
    chunks = status_chunks(text, Severity.INFO, 3)
    assert [c.chunk_seq for c in chunks] == [0, 1, 2]
    assert all(c.id == 3 for c in chunks) and all(len(c.text) <= 50 for c in chunks)
    assert join_chunks(chunks) == text
    exact = status_chunks("z" * 100, Severity.INFO, 4)
    assert len(exact) == 3 and exact[-1].text == b""  # terminating empty chunk


def test_parameters_set_refuse_and_notify() -> None:
    store = ParameterStore()
    seen: list[tuple[str, float]] = []
    store.subscribe(lambda n, v: seen.append((n, v)))
    assert [v.name for v in store.handle_request_list()][:2] == ["SP_ENABLE", "SP_RADIUS_M"]
    reply = store.handle_set("SP_RADIUS_M", 3.5)
    assert reply[0].value == 3.5 and seen == [("SP_RADIUS_M", 3.5)]
    refused = store.handle_set("SP_RADIUS_M", 1e9)
    assert refused[0].value == 3.5 and store.refused_count == 1 and len(seen) == 1
    assert store.handle_set("SP_ENABLE", 0.5)[0].value == 1.0  # integer parameter
    assert store.handle_set("SP_ACC_MAX", math.nan)[0].value == store["SP_ACC_MAX"]
    assert store.handle_set("NO_SUCH", 1.0) == []
    assert store.handle_request_read("", 1)[0].name == "SP_RADIUS_M"
    assert store.handle_request_read("SP_HORIZON_S", -1)[0].index == 4
    with pytest.raises(ValueError):
        ParamSpec("THIS_NAME_IS_TOO_LONG", 0.0, 0.0, 1.0)


def test_link_settings_from_the_service_config() -> None:
    from companion.autopilot import LinkSettings
    from companion.config import AutopilotConfig, HealthConfig
    from companion.errors import ConfigError

    s = LinkSettings.from_config(
        AutopilotConfig(url="udpout:127.0.0.1:14550", accel_max_m_s2=3.0, takeover_holdoff_s=7.0),
        HealthConfig(command_hold_s=0.2),
    )
    assert s.url == "udpout:127.0.0.1:14550" and s.component_id == 196
    assert s.accel_limits.norm_max_m_s2 == 3.0 and s.takeover.holdoff_s == 7.0
    assert s.command_hold_s == 0.2
    with pytest.raises(ConfigError):
        LinkSettings(heartbeat_timeout_s=0.0)
    with pytest.raises(ConfigError):
        LinkSettings(component_id=300)


@given(st.lists(st.floats(-1e6, 1e6), min_size=3, max_size=3), st.floats(0.1, 20.0))
def test_bounded_acceleration_is_the_numpy_clip_and_scale(a: list[float], cap: float) -> None:
    # the plain-float bound against the numpy form it replaced (np.linalg.norm may use FMA, so
    # the two agree to a few ulps, not always bit for bit)
    lim = AccelLimits(3.0, 4.0, cap, 4.5)
    per_axis = np.array([3.0, 4.0, cap])
    want = np.clip(np.array(a), -per_axis, per_axis)
    norm = float(np.linalg.norm(want))
    if norm > 4.5:
        want = want * (4.5 / norm)
    got = bound_acceleration_ned_m_s2(tuple(a), lim)
    assert got.dtype == np.float64 and got.shape == (3,)
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-300)
