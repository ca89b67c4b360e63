"""json_as_msgpack's one pass (round 11: a key's ':' read with the key, a string's bytes copied
as they are checked): keys and strings of every header size, and every way a key can lack its
':', give json.loads + msgpack.packb's bytes or are left for json (None)."""

from __future__ import annotations

import json

import msgpack
import pytest

from companion.recording.packed import json_as_msgpack


def _expected(payload: bytes) -> bytes | None:
    try:
        value = json.loads(payload)
    except ValueError:
        return None
    return msgpack.packb(value) if isinstance(value, dict) else None


@pytest.mark.parametrize("n", [0, 1, 31, 32, 33, 255, 256, 257, 65535, 65536, 70000])
def test_keys_and_strings_of_every_header_size(n: int) -> None:
    key, text = "k" * n, "v" * n
    payloads = [
        json.dumps({key: 1, "b": [text, key]}, separators=(",", ":")).encode(),
        json.dumps({"a": {key: text}, key: [{key: None}]}, separators=(",", ":")).encode(),
    ]
    got = json_as_msgpack(payloads)
    assert [None if p is None else p.data for p in got] == [_expected(p) for p in payloads]
    assert all(p is not None for p in got)


@pytest.mark.parametrize(
    "payload",
    [
        b'{"a" 1}', b'{"a"', b'{"a":', b'{"a"1}', b'{"a"::1}', b'{"a",1}', b'{"a":1,"b"}',
        b'{"a":1,"b"', b'{"a":{"b"}}', b'{"' + b"k" * 40 + b'"}',
        b'{"a":"' + b"v" * 40 + b'":1}', b'{"a":1}', b'{"a":{"b":[]}}',
    ],
)  # fmt: skip
def test_a_key_without_its_colon_is_left_for_json(payload: bytes) -> None:
    """Each alone and between two good payloads (a refused payload writes none of its bytes)."""
    good = b'{"x":"' + b"y" * 40 + b'"}'
    got = json_as_msgpack([good, payload, good])
    want = _expected(payload)
    assert (got[1] is None) == (want is None)
    if got[1] is not None:
        assert got[1].data == want
    assert got[0] is not None and got[2] is not None
    assert got[0].data == got[2].data == _expected(good)


def test_whitespace_before_the_colon_is_left_for_json() -> None:
    """(json reads it; the plain form the recorder writes has none: not taken, as before.)"""
    assert json_as_msgpack([b'{"a":{"b" :1}}', b'{"a" :1}']) == [None, None]
