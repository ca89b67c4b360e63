"""sim --fast from_above: a ball diving from ahead and above, seen by a nodding scanner.

The track's height comes from the ball's cuts by the tilted scan planes (perception's
sphere-cut height), so the vertical closing speed is seen in time and the dive is avoided.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.daemon.sim_fast import FastRun, fly_fast
from companion.recording import read_recording
from sitl_mock.scenario import load_scenario

pytestmark = pytest.mark.timeout(120)

# The scenario's ball: start and velocity (NED), contact at about 7.85 s without protection.
START_NED_M = np.array([56.0, 0.0, -22.0])
VELOCITY_NED_M_S = np.array([-2.0, 0.0, 1.5])


def test_from_above_is_avoided_and_the_track_has_the_ball_s_height(tmp_path: Path) -> None:
    sc = load_scenario("from_above")
    on = fly_fast(FastRun(sc, record_file=tmp_path / "on.mcap"))
    off = fly_fast(FastRun(sc, protect=False, record_file=tmp_path / "off.mcap"))
    assert off.collision
    assert not on.collision and on.min_separation_m is not None and on.min_separation_m > 0
    first: dict[int, float] = {}
    height_err: list[float] = []
    vd: list[float] = []
    for msg in read_recording(tmp_path / "off.mcap").topic("/decisions"):
        d = msg.json()
        t = float(d["time_s"])
        for tr in d["tracks"]:
            first.setdefault(tr["id"], t)
            if t - first[tr["id"]] < 1.0 or t > 7.8:
                continue
            down = d["vehicle_ned_m"][2] + tr["p_rel_ned_m"][2]
            height_err.append(down - (START_NED_M[2] + VELOCITY_NED_M_S[2] * t))
            vd.append(tr["v_obstacle_ned_m_s"][2])
    assert len(height_err) > 30
    # The band-of-heights measurement lagged the dive by 0.6 m rms here (the vertical speed
    # about half the truth); the cut's height follows it.
    assert float(np.sqrt(np.mean(np.square(height_err)))) < 0.4
    assert abs(float(np.mean(vd)) - VELOCITY_NED_M_S[2]) < 0.3
