"""step_dynamics in plain floats gives bit for bit what the numpy 3-vector formulas gave.

The reference below is the previous numpy implementation: a --fast recording replays and
compares exactly, so the simulator's arithmetic must not move by one ulp.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl_mock.autopilot.dynamics import (
    GRAVITY_M_S2,
    DynamicsParams,
    VehicleState,
    clip_norm,
    drag_accel_ned_m_s2,
    step_dynamics,
)

Vec = list[float]


def _reference(
    state: VehicleState,
    accel_cmd: np.ndarray,
    dt_s: float,
    params: DynamicsParams,
    thrust_on: bool,
    yaw_rad: float | None,
) -> VehicleState:
    new_yaw = state.yaw_rad if yaw_rad is None else yaw_rad
    v0 = state.velocity_ned_m_s
    drag = drag_accel_ned_m_s2(v0, params)
    if thrust_on:
        target = clip_norm(np.asarray(accel_cmd, dtype=np.float64), params.accel_limit_m_s2)
        gap = state.accel_ned_m_s2 - target
        tau = params.tau_s
        decay = math.exp(-dt_s / tau) if tau > 0.0 else 0.0
        accel = target + gap * decay
        dv = (target + drag) * dt_s + gap * tau * (1.0 - decay)
        dp = (
            v0 * dt_s
            + (target + drag) * dt_s * dt_s / 2.0
            + gap * tau * (dt_s - tau * (1.0 - decay))
        )
        net_down = float(accel[2] + drag[2])
    else:
        accel = np.zeros(3)
        total = np.array([0.0, 0.0, GRAVITY_M_S2]) + drag
        dv = total * dt_s
        dp = v0 * dt_s + total * dt_s * dt_s / 2.0
        net_down = float(total[2])
    if state.on_ground and net_down >= 0.0:
        return replace(state, velocity_ned_m_s=np.zeros(3), accel_ned_m_s2=accel, yaw_rad=new_yaw)
    velocity = v0 + dv
    position = state.position_ned_m + dp
    on_ground = False
    if position[2] >= 0.0 and velocity[2] >= 0.0:
        position = np.array([position[0], position[1], 0.0])
        velocity = np.zeros(3)
        on_ground = True
    return VehicleState(position, velocity, accel, new_yaw, on_ground)


vec = st.lists(st.floats(min_value=-50.0, max_value=50.0, allow_nan=False), min_size=3, max_size=3)


@settings(max_examples=400, deadline=None)
@given(
    p=vec,
    v=vec,
    a=vec,
    cmd=vec,
    dt=st.sampled_from([0.01, 0.005, 0.02, 0.0123]),
    thrust_on=st.booleans(),
    on_ground=st.booleans(),
    tau=st.sampled_from([0.15, 0.0, 0.4]),
    yaw=st.one_of(st.none(), st.floats(min_value=-3.2, max_value=3.2)),
)
def test_float_dynamics_match_the_numpy_reference_exactly(
    p: Vec,
    v: Vec,
    a: Vec,
    cmd: Vec,
    dt: float,
    thrust_on: bool,
    on_ground: bool,
    tau: float,
    yaw: float | None,
) -> None:
    params = DynamicsParams(tau_s=tau)
    state = VehicleState(np.array(p), np.array(v), np.array(a), 0.3, on_ground)
    got = step_dynamics(state, np.array(cmd), dt, params, thrust_on=thrust_on, yaw_rad=yaw)
    want = _reference(state, np.array(cmd), dt, params, thrust_on, yaw)
    for name in ("position_ned_m", "velocity_ned_m_s", "accel_ned_m_s2"):
        g, w = getattr(got, name), getattr(want, name)
        assert g.dtype == np.float64 and g.shape == (3,)
        assert g.tobytes() == w.tobytes(), name  # bit for bit, signed zeros included
    assert got.yaw_rad == want.yaw_rad
    assert got.on_ground == want.on_ground
