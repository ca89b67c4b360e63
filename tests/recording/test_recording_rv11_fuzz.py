"""Review (round 11) of the recorded JSON -> msgpack pass (643a6db: a key's ':' read with the
key, string bytes copied while checked and moved up for str8/16/32 headers): random plain JSON
(long strings and keys, deep nesting, many payloads back to back, refused payloads between
taken ones) gives json.loads + msgpack.packb's bytes, or None where json must decide."""

from __future__ import annotations

import json
from typing import Any

import msgpack
import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from companion.recording.packed import json_as_msgpack

_TEXT = st.one_of(
    st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=40),
    st.integers(0, 3).map(lambda i: "x" * (31, 32, 255, 256)[i]),
    st.integers(0, 1).map(lambda i: "y" * (65535, 65536)[i]),
    st.text(max_size=5),  # (unicode, escapes: json decides)
)
_LEAF = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**63), 2**64),
    _TEXT,
    st.floats(allow_nan=False, allow_infinity=False),
)
_VALUE = st.recursive(
    _LEAF,
    lambda inner: st.one_of(st.lists(inner, max_size=6), st.dictionaries(_TEXT, inner, max_size=6)),
    max_leaves=30,
)


def _expected(payload: bytes) -> bytes | None:
    value: Any = json.loads(payload)
    return msgpack.packb(value) if isinstance(value, dict) else None


# 75 examples (not 150: generating the payloads is nearly all of the time) of up to five
# payloads each, plus the three fixed ones every example: each string header class (the long
# strings are drawn as their own leaves) and nesting depth is still met many times (checked:
# a pass wrong only at str16 fails it). Keys of each header class are pinned: a pass wrong
# only at a str8 key was found by 150 examples, not by 75.
@settings(max_examples=75, deadline=None)
@example([{"k" * 32: 1, "q" * 40: {"r" * 255: [1], "s" * 256: {"t" * 31: "u" * 32}}}])
@given(st.lists(st.dictionaries(_TEXT, _VALUE, max_size=8), min_size=1, max_size=5))
def test_random_payloads_give_packb_of_json_loads(values: list[dict[str, Any]]) -> None:
    payloads = [json.dumps(v, separators=(",", ":")).encode() for v in values]
    payloads.append(b'{"a":"\xc3\xa9"}')  # (refused: not ASCII)
    payloads.append(b'{"b":' + b'"' + b"z" * 300)  # (refused: runs past its end)
    payloads.append(json.dumps({"c": "q" * 300}, separators=(",", ":")).encode())
    got = json_as_msgpack(payloads)
    assert len(got) == len(payloads)
    for p, g in zip(payloads, got, strict=True):
        if g is not None:
            assert g.data == _expected(p), p[:80]
    assert got[-3] is None and got[-2] is None and got[-1] is not None


def test_a_long_string_at_the_very_end_of_the_text_stays_in_bounds() -> None:
    """The string is copied before its header is known, then moved up by its header's extra
    bytes: the last payload's last string, of every header size, into out's last bytes."""
    for n in (31, 32, 255, 256, 65535, 65536):
        payload = b'{"k":"' + b"v" * n + b'"}'
        got = json_as_msgpack([b'{"a":1}', payload])
        assert got[1] is not None and got[1].data == _expected(payload)
        # nested deep: the closes after it
        deep = b'{"k":' + b"[" * 63 + b'"' + b"w" * n + b'"' + b"]" * 63 + b"}"
        got = json_as_msgpack([deep])
        assert got[0] is not None and got[0].data == _expected(deep)


def test_payloads_of_tiny_strings_fill_the_worst_case_room() -> None:
    """Many one-character strings and empty containers (the most msgpack bytes a JSON byte)."""
    rng = np.random.default_rng(1113)
    for _ in range(20):
        items = [rng.choice(['""', '"a"', "[]", "{}", "0", "1"]) for _ in range(200)]
        payload = ('{"k":[' + ",".join(items) + "]}").encode()
        got = json_as_msgpack([payload] * 3)
        assert all(g is not None and g.data == _expected(payload) for g in got)
