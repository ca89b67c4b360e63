"""The recorder's decision JSON (decision_payload, orjson): the standard encoder's values."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.recording.recorder import decision_payload

_FINITE = st.floats(allow_nan=False, allow_infinity=False)
_LEAVES = st.one_of(st.none(), st.booleans(), st.integers(-(2**53), 2**53), _FINITE, st.text())
_RECORDS = st.recursive(
    _LEAVES,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(), inner, max_size=4)
    ),
    max_leaves=20,
)


@given(st.dictionaries(st.text(), _RECORDS, max_size=6))
def test_the_payload_reads_back_as_the_standard_encoders_values(record: dict[str, object]) -> None:
    standard = json.dumps(record, separators=(",", ":"), allow_nan=False)
    got = decision_payload(record)
    assert json.loads(got) == json.loads(standard)


def test_the_payload_is_compact() -> None:
    assert decision_payload({"a": [1, 2.5], "b": {"c": "d e"}}) == b'{"a":[1,2.5],"b":{"c":"d e"}}'


def test_numpy_values_are_recorded_as_lists_and_floats() -> None:
    rec = {"p": np.array([1.0, 2.5]), "s": np.float64(0.25), "i": np.int64(3)}
    assert json.loads(decision_payload(rec)) == {"p": [1.0, 2.5], "s": 0.25, "i": 3}


def test_small_numbers_keep_their_value() -> None:
    for x in (1e-05, 1e-07, -1.2326408837567743e-05, 5e-324, 1e16):
        assert json.loads(decision_payload({"v": x}))["v"] == x


def test_a_non_finite_number_is_written_as_null() -> None:
    assert json.loads(decision_payload({"a": math.nan, "b": math.inf})) == {"a": None, "b": None}


def test_an_object_json_cannot_hold_is_a_type_error() -> None:
    with pytest.raises(TypeError, match="cannot record as JSON"):
        decision_payload({"x": object()})
