"""The pipeline's StepResult made by its slots' setters is StepResult's own: equal field by
field, as frozen, the same type."""

from __future__ import annotations

import dataclasses

import pytest

from companion.daemon import pipeline
from companion.daemon.policy import PolicyAction, Verdict


def test_step_result_by_setters_is_the_dataclass() -> None:
    record = {"seq": 1}
    actions: list[PolicyAction] = []
    verdict = Verdict(False, True, (0.0, 0.0, 0.0), reason="r")
    got = pipeline._new_step_result(record, actions, None, verdict)  # type: ignore[arg-type]
    want = pipeline.StepResult(record, actions, None, verdict)  # type: ignore[arg-type]
    assert type(got) is pipeline.StepResult and got == want
    assert got.record is record and got.actions is actions and got.verdict is verdict
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.record = {}  # type: ignore[misc]
