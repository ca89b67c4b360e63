"""The recorder's pose fast path writes exactly what the JSON encoder writes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.recording.recorder import pose_json, pose_to_record
from companion.types import PoseSample

_ANY_FLOAT = st.floats(allow_nan=False, allow_infinity=False, width=64)


def _reference(sample: PoseSample) -> bytes:
    return json.dumps(pose_to_record(sample), separators=(",", ":"), allow_nan=False).encode()


@given(st.lists(_ANY_FLOAT, min_size=10, max_size=10))
def test_pose_json_is_the_encoders_output(v: list[float]) -> None:
    sample = PoseSample(
        time_s=v[0],
        position_ned_m=np.array(v[1:4]),
        velocity_ned_m_s=np.array(v[4:7]),
        roll_rad=v[7],
        pitch_rad=v[8],
        yaw_rad=v[9],
    )
    assert pose_json(sample) == _reference(sample)
    assert json.loads(pose_json(sample)) == pose_to_record(sample)


def test_pose_json_refuses_nan_like_the_encoder() -> None:
    sample = PoseSample(
        time_s=1.0,
        position_ned_m=np.array([0.0, float("nan"), 0.0]),
        velocity_ned_m_s=np.zeros(3),
        roll_rad=0.0,
        pitch_rad=0.0,
        yaw_rad=0.0,
    )
    with pytest.raises(ValueError):
        pose_json(sample)
