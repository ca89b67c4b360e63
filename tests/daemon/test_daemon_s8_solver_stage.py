"""The solver stage's verdicts built by their slots' setters are the dataclass's own."""

from __future__ import annotations

import dataclasses

import pytest

from companion.daemon.policy import Verdict
from companion.daemon.stages import _verdict


def test_verdict_by_setters_is_the_dataclass() -> None:
    args = (True, False, (1.0, -2.0, 0.5), "r", 1.5, None, 2.5, 7.0, 3)
    v = _verdict(*args)
    assert v == Verdict(*args) and type(v) is Verdict
    assert dataclasses.astuple(v) == dataclasses.astuple(Verdict(*args))
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.threat = False  # type: ignore[misc]
