"""The policy's commands built by Accelerate's slot setters are the dataclass's own, and the
commanded and holding scans still stream them (bounded; zero while holding)."""

from __future__ import annotations

import dataclasses

import pytest

from companion.daemon.policy import Accelerate, CommandPolicy, Verdict, _accelerate


def test_accelerate_by_setters_is_the_dataclass() -> None:
    a = _accelerate((1.0, -2.0, 0.5), 3.25)
    assert type(a) is Accelerate and a == Accelerate((1.0, -2.0, 0.5), 3.25)
    assert dataclasses.astuple(a) == ((1.0, -2.0, 0.5), 3.25)
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.valid_until_s = 0.0  # type: ignore[misc]


def test_commanded_then_holding_scans_stream_their_accelerations() -> None:
    p = CommandPolicy(mode="protect", accel_max_m_s2=6.0, command_hold_s=0.3, clear_hold_s=1.0)
    threat = Verdict(True, True, (30.0, 40.0, 0.0), reason="t")
    acts, cmd = p.step(threat, now_s=0.0, healthy=True, link_commanding=False)
    assert cmd == "accel" and acts[-1] == Accelerate((3.5999999999999996, 4.8, 0.0), 0.3)
    clear = Verdict(False, True, (0.0, 0.0, 0.0), reason="clear")
    acts, cmd = p.step(clear, now_s=0.5, healthy=True, link_commanding=True)
    assert cmd == "hold" and acts[-1] == Accelerate((0.0, 0.0, 0.0), 0.8)
