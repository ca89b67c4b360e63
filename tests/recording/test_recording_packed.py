"""``json_as_msgpack`` (replay's compiled read of recorded JSON) against ``msgpack.packb`` of
``json.loads``: every payload it takes gives exactly those bytes and the decoded head; what it
does not take (outside the plain subset, or not JSON) is left to json."""

from __future__ import annotations

import json
import math
from typing import Any

import msgpack
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from companion.recording.packed import json_as_msgpack
from companion.recording.recorder import decision_payload

_KEYS = st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=40)
_FLOATS = st.floats(allow_nan=False, allow_infinity=False)
_ROUNDED = st.builds(round, st.floats(-1e6, 1e6), st.integers(0, 6))  # as records hold
_SCALARS = (
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**63 - 1)
    | _FLOATS
    | _ROUNDED
    | st.sampled_from([0.0, -0.0, 1e22, 1e-22, 123456789012345678.0, 5e-324, 1.7976931348623e308])
    | st.text(max_size=40)
)
_VALUES = st.recursive(
    _SCALARS,
    lambda inner: st.lists(inner, max_size=20) | st.dictionaries(_KEYS, inner, max_size=20),
    max_leaves=30,
)
_OBJECTS = st.dictionaries(_KEYS, _VALUES, max_size=25)


def _check(payloads: list[bytes]) -> list[Any]:
    got = json_as_msgpack(payloads)
    assert len(got) == len(payloads)
    for payload, packed in zip(payloads, got, strict=True):
        if packed is None:
            continue
        obj = json.loads(payload)  # taken: it is JSON, and reads as these bytes say
        assert isinstance(obj, dict)
        assert packed.data == msgpack.packb(obj)
        head = None
        if (
            isinstance(obj.get("scanner"), str)
            and type(obj.get("scan_s")) in (int, float)
            and type(obj.get("time_s")) in (int, float)
        ):
            head = (obj["scanner"], float(obj["scan_s"]), float(obj["time_s"]))
        if packed.head is not None or head is not None:
            assert packed.head is not None and head is not None
            assert packed.head[0] == head[0]
            assert [math.copysign(1, v) for v in packed.head[1:]] == [
                math.copysign(1, v) for v in head[1:]
            ]
            assert packed.head[1:] == head[1:]
    return got


# 50 examples each of the two below (not 100: generating the records is nearly all of the
# time; every msgpack size class is pinned by test_every_size_class_of_msgpack): up to three
# records of up to 25 keys of trees of 30 leaves (checked: a pass wrong only for a float with
# an exponent fails each). A map16 record is pinned: a pass wrong only for map16 passed the
# first at 100 examples too (its wide records are mostly of keys json must decide), the
# second at 50 (at 100 it was found).
@settings(max_examples=50, deadline=None)
@given(st.lists(_OBJECTS, min_size=1, max_size=3))
@example([{f"k{i}": i * 0.5 for i in range(16)}, {"m": {str(i): [i] for i in range(17)}}])
def test_compact_json_reads_as_msgpack_of_what_json_reads(objs: list[dict[str, Any]]) -> None:
    _check([decision_payload(o) for o in objs])


_PLAIN_TEXT = st.text(
    st.characters(min_codepoint=32, max_codepoint=126, exclude_characters='"\\'), max_size=40
)
_PLAIN = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**18) + 1, 10**18 - 1)
    | _ROUNDED
    | st.sampled_from([0.0, -0.0, 1e22, 1e-22, 0.1, 2.8249])
    | _PLAIN_TEXT,
    lambda inner: st.lists(inner, max_size=12) | st.dictionaries(_PLAIN_TEXT, inner, max_size=12),
    max_leaves=30,
)


@settings(max_examples=50, deadline=None)  # (see above)
@given(st.lists(st.dictionaries(_PLAIN_TEXT, _PLAIN, max_size=25), min_size=1, max_size=3))
@example([{f"k{i}": i * 0.5 for i in range(16)}, {"m": {str(i): [i] for i in range(17)}}])
def test_what_the_recorder_writes_is_taken(objs: list[dict[str, Any]]) -> None:
    """Records of rounded floats (at most 15 significant digits: the exact path's), plain
    strings and int64 integers, written as the recorder writes them, are all taken."""
    got = _check([decision_payload(o) for o in objs])
    assert all(g is not None for g in got)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.sampled_from(
            ['{"a":1}', "{", "}", "[", "]", ",", ":", '"x"', "1", "-", "0", "01", "1.", ".5",
             "1e", "1e+", "true", "tru", "null", "nul", "false", " ", "\\", "NaN", "Infinity",
             '"\\u0041"', "1.5", "-0", "-0.0", "{}", "[]", '"a":', "\x00", "\u00e9"]
        ),
        max_size=12,
    )
)  # fmt: skip
def test_arbitrary_text_is_taken_only_when_it_is_json_that_reads_so(pieces: list[str]) -> None:
    payload = ("{" + "".join(pieces)).encode()
    got = json_as_msgpack([payload])[0]
    if got is not None:
        _check([payload])
    else:
        try:
            obj = json.loads(payload)
        except (json.JSONDecodeError, UnicodeDecodeError):
            return
        assert isinstance(obj, dict)  # json reads it: something outside the plain subset
        assert (
            any(c in payload for c in b" \\\x00")
            or any(b > 126 for b in payload)
            or b"NaN" in payload
            or b"Infinity" in payload
            or b"-0" in payload
            or b"1." in payload
        )


@pytest.mark.parametrize(
    "value",
    [
        127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 10**18 - 1, -1, -32, -33, -128,
        -129, -32768, -32769, -(2**31), -(2**31) - 1, -(10**18) + 1, 0,
        "x" * 31, "x" * 32, "x" * 255, "x" * 256, "x" * 65535, "x" * 65536,
        list(range(15)), list(range(16)), list(range(65536)), {str(i): i for i in range(16)},
        {str(i): i for i in range(65536)}, -0.0, 0.5, 2.8249, -1.25e-7, 1e22, 123456.0,
    ],
)  # fmt: skip
def test_every_size_class_of_msgpack(value: Any) -> None:
    payload = decision_payload({"v": value})
    got = _check([payload])[0]
    assert got is not None


def test_not_taken() -> None:
    payloads = [
        b'{"a": 1}',  # whitespace
        b'{"a":"\\u0041"}',  # an escape
        b'{"a":NaN}',
        b'{"a":1e400}',
        b'{"a":12345678901234567890}',  # beyond int64
        b'{"a":0.1234567890123456789}',  # more digits than the exact path takes
        b"[1,2]",  # not an object
        b'{"a":1}x',
        b'{"a":1,}',
        b'{"a":01}',
        b"",
        b'{"a":' + b"[" * 70 + b"]" * 70 + b"}",  # deeper than the stack
        '{"a":"é"}'.encode(),
    ]
    assert json_as_msgpack(payloads) == [None] * len(payloads)


def test_the_head_is_read_only_when_each_key_is_there_once_with_its_kind() -> None:
    base = '"scanner":"front","scan_s":1.5,"time_s":2'
    got = json_as_msgpack(
        [
            ("{" + base + "}").encode(),
            ('{"seq":1,' + base + ',"x":{"scan_s":9.0}}').encode(),  # nested: not the head's
            ("{" + base + ',"scan_s":3.0}').encode(),  # repeated: json keeps the last
            (b'{"scanner":"front","scan_s":null,"time_s":2}'),
            (b'{"scanner":1,"scan_s":1.5,"time_s":2}'),
            (b'{"scanner":"front","scan_s":1.5}'),
            (b'{"scanner":"front","scan_s":-0,"time_s":-0.0}'),
        ]
    )
    assert [g is not None for g in got] == [True] * 7
    heads = [g.head for g in got if g is not None]
    assert heads[:2] == [("front", 1.5, 2.0)] * 2
    assert heads[2:6] == [None] * 4
    assert heads[6] is not None
    assert math.copysign(1, heads[6][1]) == 1.0 and math.copysign(1, heads[6][2]) == -1.0
    _check([("{" + base + "}").encode()])
