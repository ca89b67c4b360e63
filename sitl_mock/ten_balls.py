"""Generated scenarios: a wall of ten balls, the daemon's load case (benches and tests).

Ten spheres in view of one LMS291 at 75 scans/s (180 deg at 1 deg): the worst case the daemon's
latency, CPU and replay figures are measured on, and the recording the replay tests use.
"""

from __future__ import annotations

_TEN_BALLS = """
name = "ten-balls"
description = "bench: ten spheres in view{extra}"
duration_s = {duration}
autopilot = "px4"
seed = 7

[vehicle]
start_ned_m = [0.0, 0.0, -10.0]
cruise_velocity_ned_m_s = [{cruise}, 0.0, 0.0]

[[scanner]]
name = "front"
position_body_m = [0.2, 0.0, 0.05]
angle_deg = 180
resolution_deg = 1.0
unit = "cm"

[world]
ground_down_m = 0.0
"""


def ten_balls_toml(duration_s: float, *, closing: bool) -> str:
    """Ten spheres ahead, 75 scans/s (180 deg at 1 deg).

    ``closing``: a wall of ten overlapping balls (radius 2.2 m, 4 m apart, 40 m wide) 25 m ahead
    of a vehicle cruising at 3 m/s, the middle two drifting at it at 0.5 m/s: the protection
    takes over and keeps commanding while the wall stays ahead (about 40 s with the latency
    bench's gentle turn; with drifting at 2 m/s the vehicle was round the wall's end in 14 s).
    A load case, not an avoidance test: with that gentle a turn the drifting balls do reach it.
    Otherwise the vehicle hovers and ten balls (radius 0.8 m) 22-32 m ahead, spread over +-18 m,
    drift sideways, all ten in view throughout.
    """
    text = _TEN_BALLS.format(
        extra=", two closing" if closing else "",
        duration=duration_s,
        cruise=3.0 if closing else 0.0,
    )
    for i in range(10):
        east = -18.0 + 4.0 * i
        north = 25.0 if closing else 22.0 + 5.0 * (i % 3)
        radius = 2.2 if closing else 0.8
        vn = -0.5 if closing and i in (4, 5) else 0.0
        ve = 0.0 if closing else 0.3  # all the same way: no ball drifts behind another
        text += (
            f'\n[[obstacle]]\nname = "ball{i}"\nshape = "sphere"\nradius_m = {radius}\n'
            f"start_ned_m = [{north}, {east}, -10.0]\nvelocity_ned_m_s = [{vn}, {ve}, 0.0]\n"
        )
    return text
