"""The /decisions reader's numbers (its pass takes jsonnum's scanner inlined): every JSON number
it takes reads as ``json`` reads it, bit for bit; one it cannot convert exactly falls back to
``json`` (None)."""

from __future__ import annotations

import json

import msgpack
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.recording.jsonnum import _scan_number_kernel
from companion.recording.packed import AllRead, json_as_msgpack

_NUMBER = st.from_regex(r"\A-?(0|[1-9][0-9]{0,24})(\.[0-9]{1,24})?([eE][-+]?[0-9]{1,4})?\Z")


def _short(number: str) -> bool:
    """At most 15 significant digits and a decimal exponent within 10**+-22 (a float: the
    exact fast path), or an integer of at most 18 digits."""
    body, _, exp = number.lstrip("-").lower().partition("e")
    whole, dot, frac = body.partition(".")
    significant = len((whole + frac).lstrip("0"))
    if not dot and not exp:
        return significant <= 18
    return significant <= 15 and -22 <= int(exp or "0") - len(frac) <= 22


@settings(max_examples=500, deadline=None)
@given(st.lists(_NUMBER, min_size=1, max_size=6))
def test_numbers_read_as_json_reads_them_or_fall_back(numbers: list[str]) -> None:
    payload = ('{"a":[' + ",".join(numbers) + "]}").encode()
    got = json_as_msgpack([payload])[0]
    values = json.loads(payload)["a"]
    if got is None:  # falling back is always safe; but a short number never needs to
        assert not all(_short(n) for n in numbers)
        return
    assert got.data == msgpack.packb({"a": values})
    for n, v in zip(numbers, values, strict=True):
        text = np.frombuffer(n.encode(), np.uint8)
        end, ok, *_ = _scan_number_kernel(text, 0, text.shape[0])
        assert ok and end == text.shape[0]  # (the grammar the reader took it by)
        assert type(v) in (int, float)


@settings(max_examples=300, deadline=None)
@given(
    st.integers(-(10**15) + 1, 10**15 - 1), st.integers(0, 7), st.sampled_from(["", "e-3", "E+2"])
)
def test_short_decimals_are_always_taken(mantissa: int, shift: int, exponent: str) -> None:
    digits = str(abs(mantissa)).rjust(shift + 1, "0")
    text = ("-" if mantissa < 0 else "") + (
        digits[: len(digits) - shift] + ("." + digits[len(digits) - shift :] if shift else "")
    ) + exponent  # fmt: skip
    payload = ('{"x":' + text + "}").encode()
    got = json_as_msgpack([payload])[0]
    assert got is not None and got.data == msgpack.packb(json.loads(payload))


def test_all_read_only_when_every_payload_has_its_head() -> None:
    head = b'{"scanner":"front","scan_s":1.5,"time_s":2,"x":[1,2.25]}'
    assert type(json_as_msgpack([head, head])) is AllRead
    assert type(json_as_msgpack([])) is AllRead
    for other in (b'{"a": 1}', b'{"scanner":"front"}'):  # not taken; taken without a head
        got = json_as_msgpack([head, other])
        assert type(got) is list and got[0] is not None and got[0].head == ("front", 1.5, 2.0)
