"""Recorded JSON objects as msgpack bytes: replay's way to compare a recorded decision with a new
record without decoding the recorded one.

Decoding a ~1 kB decision record with ``json`` costs ~12 us (and encoding the new record with
the recorder's JSON encoder ~28 us: the shortest float repr is the cost), a tenth of replay's
per-scan budget. :func:`json_as_msgpack` reads many recorded payloads in one compiled pass
instead and writes each as the bytes ``msgpack.packb`` gives for what ``json.loads`` reads from
it; ``msgpack.packb`` of the new record (~5 us, floats as their 8 IEEE bytes) equal to those
bytes means the two are the same value, item for item and bit for bit (msgpack tells maps,
arrays, strings, ints, floats, booleans and null apart, keeps the key order and every float's
bits): the field-by-field comparison of the two then finds nothing. Any other outcome is judged
by decoding, as before. (msgpack packs a tuple as an array, as a list: a tuple in the new record
would compare equal to the recorded list where ``!=`` says they differ. The pipeline's records
hold lists only, as JSON does; a record built otherwise must not rely on that difference.)

The new record's side: the pipeline writes its msgpack bytes straight from its rounded floats
(:class:`companion.daemon.pipeline.StepResult`'s ``packed``, stepping over msgpack items with
:func:`_msgpack_item_end_kernel`), so a reproduced decision needs no dict at all; replay keeps
its decisions as those bytes (:class:`PackedRecords`), each decoded when first read.

Only the plain form a JSON encoder writes without options is taken (what the recorder writes):
no whitespace, strings of printable ASCII without escapes, integers of at most 18 digits,
numbers with a fraction or an exponent whose value the fast exact path gives (Clinger's: an
integer mantissa up to 2**53 times or over an exact power of ten up to 10**22, one IEEE
operation: the correctly rounded value ``float`` gives), at most 64 levels of nesting, an object
at the top. Anything else (a NaN, ``1e400``, a ``\\u`` escape, malformed JSON) is not taken: the
caller decodes that payload with ``json``, which reads it (or raises) as it always has.
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Iterable, Iterator, Sequence
from typing import Any, NamedTuple, overload

import msgpack
import numpy as np
from numpy.typing import NDArray

from companion.jit import kernel
from companion.recording.jsonnum import scan_number

# 10**0 .. 10**22: every one exact in float64 (5**22 < 2**53), from exact integers
_EXACT_POWERS_OF_TEN = np.array([float(10**i) for i in range(23)])
_MAX_DEPTH = 64


@kernel(
    "void(Array(uint8, 1, 'C', readonly=True), int64[:], float64[:], uint8[:], int64[:], "
    "boolean[:], int64[:, :], float64[:, :], boolean[:], int64[:, :])"
)
def _json_msgpack_kernel(
    text: NDArray[np.uint8],
    ends: NDArray[np.int64],
    powers: NDArray[np.float64],
    out: NDArray[np.uint8],
    out_ends: NDArray[np.int64],
    taken: NDArray[np.bool_],
    head_name: NDArray[np.int64],
    head_times: NDArray[np.float64],
    head_ok: NDArray[np.bool_],
    stack: NDArray[np.int64],
) -> None:  # pragma: no cover (compiled; tested against json.loads and msgpack.packb)
    """The payloads ``text`` holds back to back (payload i ends at ``ends[i]``), each as the
    msgpack bytes of the JSON value it is (msgpack-python's default form: the smallest int,
    str and container headers, floats as 0xcb and 8 big-endian bytes), payload i's bytes in
    ``out`` up to ``out_ends[i]`` (from the previous payload's end) when ``taken[i]``, none
    otherwise. Taken: exactly the plain JSON subset of the module docstring, an object at the
    top.

    The head replay needs before it can process the decision's scan, from the same pass: the
    top-level ``scanner`` (a string: its start and length in ``text``, ``head_name[i]``),
    ``scan_s`` and ``time_s`` (numbers, as ``float`` of what json reads: ``head_times[i]``);
    ``head_ok[i]`` when the payload is taken and each of the three is there once with a value
    of that kind (so json's dict holds exactly these: a repeated key would hold the last).

    One pass: each value is written as it is read. A container's count is known only at its
    close, its header comes first: the header's room is kept at its open (3 bytes at the top,
    where a record's 16 or more keys need a map16; 1 byte, a fix header, inside), and at the
    close the body is moved when the header needs other room (rare: the same bytes as written
    with the count known). ``out`` holds at least 3 bytes a byte of ``text`` plus 16 a payload
    (no value's msgpack is longer than 3 bytes a byte of its JSON; the room kept never exceeds
    the header's own but at the top); ``stack`` ``_MAX_DEPTH`` rows (each open container's
    kind: 0 an object, 1 an array; its count; where its header's room starts in ``out``)."""
    fs = np.empty(1, np.float64)
    bits = fs.view(np.uint64)
    o = 0
    start = 0
    for i in range(ends.shape[0]):
        end = ends[i]
        base = o
        pos = start
        depth = 0
        good = end > start and text[start] == 123  # {
        want = 0  # the next value is the top-level scanner (1), scan_s (2), time_s (3)
        seen_name = seen_scan = seen_time = 0
        head_bad = False
        # state: 0 a value, 1 a value or ']', 2 a key or '}', 3 a key, 5 ',' or close, 6 done
        # (a key's ':' is read with the key)
        state = 0
        while good and pos < end:
            c = text[pos]
            if state == 6:
                good = False
                break
            closing = False
            if state == 5:
                is_object = stack[depth - 1, 0] == 0
                if c == 44:  # ,
                    pos += 1
                    state = 3 if is_object else 0
                    continue
                if (is_object and c == 125) or (not is_object and c == 93):  # } ]
                    closing = True
                else:
                    good = False
                    break
            elif (state == 2 and c == 125) or (state == 1 and c == 93):  # empty {} or []
                closing = True
            if closing:  # the container's header, now that its count is known
                pos += 1
                depth -= 1
                kind = stack[depth, 0]
                n = stack[depth, 1]
                at = stack[depth, 2]
                kept = 3 if depth == 0 else 1
                size = 1 if n < 16 else (3 if n < 65536 else 5)
                if size != kept:  # move the body to the header's own room
                    delta = size - kept
                    if delta > 0:
                        for q in range(o - 1, at + kept - 1, -1):
                            out[q + delta] = out[q]
                    else:
                        for q in range(at + kept, o):
                            out[q + delta] = out[q]
                    o += delta
                if size == 1:
                    out[at] = (0x80 if kind == 0 else 0x90) | n
                elif size == 3:
                    out[at] = 0xDE if kind == 0 else 0xDC
                    out[at + 1] = n >> 8
                    out[at + 2] = n & 0xFF
                else:
                    out[at] = 0xDF if kind == 0 else 0xDD
                    out[at + 1] = (n >> 24) & 0xFF
                    out[at + 2] = (n >> 16) & 0xFF
                    out[at + 3] = (n >> 8) & 0xFF
                    out[at + 4] = n & 0xFF
                state = 5 if depth else 6
                continue
            if state == 2 or state == 3:
                if c != 34:  # a key is a string
                    good = False
                    break
                stack[depth - 1, 1] += 1  # one more pair in the object
            elif depth and stack[depth - 1, 0] == 1:  # a value in an array
                stack[depth - 1, 1] += 1  # one more item in it
            # a token at pos: a key (state 2, 3) or a value (state 0, 1)
            is_key = state == 2 or state == 3
            if c == 34:  # "
                # the bytes copied as they are checked, after a fixstr header's room (moved
                # up when the string is longer: rare)
                q = pos + 1
                w = o + 1
                while q < end:
                    b = text[q]
                    if b == 34:
                        break
                    if b < 32 or b > 126 or b == 92:  # control, non-ASCII, \ (escapes)
                        good = False
                        break
                    out[w] = b
                    w += 1
                    q += 1
                if not good or q >= end:
                    good = False
                    break
                s = pos + 1
                size = q - s
                # str: fixstr, str8, str16, str32, then the bytes
                if size < 32:
                    out[o] = 0xA0 | size
                    o += 1 + size
                else:
                    extra = 1 if size < 256 else (2 if size < 65536 else 4)
                    for q2 in range(size - 1, -1, -1):
                        out[o + 1 + extra + q2] = out[o + 1 + q2]
                    if size < 256:
                        out[o] = 0xD9
                        out[o + 1] = size
                    elif size < 65536:
                        out[o] = 0xDA
                        out[o + 1] = size >> 8
                        out[o + 2] = size & 0xFF
                    else:
                        out[o] = 0xDB
                        out[o + 1] = (size >> 24) & 0xFF
                        out[o + 2] = (size >> 16) & 0xFF
                        out[o + 3] = (size >> 8) & 0xFF
                        out[o + 4] = size & 0xFF
                    o += 1 + extra + size
                if is_key:
                    want = 0
                    if depth == 1 and size == 7:
                        if (
                            text[s] == 115 and text[s + 1] == 99 and text[s + 2] == 97
                            and text[s + 3] == 110 and text[s + 4] == 110
                            and text[s + 5] == 101 and text[s + 6] == 114
                        ):  # fmt: skip
                            want = 1  # scanner
                            seen_name += 1
                    elif depth == 1 and size == 6 and text[s + 4] == 95 and text[s + 5] == 115:
                        if (
                            text[s] == 115 and text[s + 1] == 99 and text[s + 2] == 97
                            and text[s + 3] == 110
                        ):  # fmt: skip
                            want = 2  # scan_s
                            seen_scan += 1
                        elif (
                            text[s] == 116 and text[s + 1] == 105 and text[s + 2] == 109
                            and text[s + 3] == 101
                        ):  # fmt: skip
                            want = 3  # time_s
                            seen_time += 1
                elif want:
                    if want == 1:
                        head_name[i, 0] = s
                        head_name[i, 1] = size
                    else:
                        head_bad = True
                    want = 0
                pos = q + 1
                if is_key:  # its ':' at once (no whitespace in the plain form)
                    if pos >= end or text[pos] != 58:
                        good = False
                        break
                    pos += 1
                    state = 0
                else:
                    state = 5 if depth else 6
                continue
            if want and (c == 123 or c == 91 or c == 116 or c == 102 or c == 110):
                head_bad = True  # the head's keys have a string or a number
            if c == 123 or c == 91:  # { [
                want = 0
                if depth == stack.shape[0]:
                    good = False
                    break
                stack[depth, 0] = 0 if c == 123 else 1
                stack[depth, 1] = 0
                stack[depth, 2] = o
                o += 3 if depth == 0 else 1  # the header's room (see the docstring)
                depth += 1
                pos += 1
                state = 2 if c == 123 else 1
                continue
            if c == 116 or c == 102 or c == 110:  # true false null
                if c == 116:
                    size = 4
                    good = end - pos >= 4 and (
                        text[pos + 1] == 114 and text[pos + 2] == 117 and text[pos + 3] == 101
                    )
                    out[o] = 0xC3
                elif c == 102:
                    size = 5
                    good = end - pos >= 5 and (
                        text[pos + 1] == 97 and text[pos + 2] == 108 and text[pos + 3] == 115
                        and text[pos + 4] == 101
                    )  # fmt: skip
                    out[o] = 0xC2
                else:
                    size = 4
                    good = end - pos >= 4 and (
                        text[pos + 1] == 117 and text[pos + 2] == 108 and text[pos + 3] == 108
                    )
                    out[o] = 0xC0
                if not good:
                    break
                o += 1
                want = 0
                pos += size
                state = 5 if depth else 6
                continue
            # a number: -?(0|[1-9][0-9]*)(\.[0-9]+)?([eE][-+]?[0-9]+)? (jsonnum's scanner,
            # inlined): the mantissa of its first 18 significant digits, how many it has, the
            # fraction digits in the mantissa, the exponent
            pos, found, negative, mantissa, significant, shift, exponent, is_float = scan_number(
                text, pos, end
            )
            if not found:
                good = False
                break
            if is_float:
                e10 = exponent - shift
                if not (significant < 18 and mantissa <= 9007199254740992 and -22 <= e10 <= 22):
                    good = False  # not the exact fast path: json reads it
                    break
                v = float(mantissa) * powers[e10] if e10 >= 0 else float(mantissa) / powers[-e10]
                v = -v if negative else v
                # float 64, big-endian
                fs[0] = v
                b = bits[0]
                out[o] = 0xCB
                for q in range(8):
                    out[o + 8 - q] = b & np.uint64(0xFF)
                    b = b >> np.uint64(8)
                o += 9
            else:
                if significant > 18:
                    good = False  # beyond int64's sure range: json reads it
                    break
                n = -mantissa if negative else mantissa
                v = float(n)  # correctly rounded, as float() of json's int
                # int: the smallest form msgpack-python packs it in
                if 0 <= n < 128 or -32 <= n < 0:
                    out[o] = n & 0xFF
                    o += 1
                else:
                    if n >= 0:
                        if n < 256:
                            out[o] = 0xCC
                            size = 1
                        elif n < 65536:
                            out[o] = 0xCD
                            size = 2
                        elif n < 4294967296:
                            out[o] = 0xCE
                            size = 4
                        else:
                            out[o] = 0xCF
                            size = 8
                    elif n >= -128:
                        out[o] = 0xD0
                        size = 1
                    elif n >= -32768:
                        out[o] = 0xD1
                        size = 2
                    elif n >= -2147483648:
                        out[o] = 0xD2
                        size = 4
                    else:
                        out[o] = 0xD3
                        size = 8
                    for q in range(size):
                        out[o + size - q] = n & 0xFF
                        n = n >> 8
                    o += size + 1
            if want == 1:
                head_bad = True
            elif want:
                head_times[i, want - 2] = v
            want = 0
            state = 5 if depth else 6
        good = good and state == 6
        taken[i] = good
        head_ok[i] = good and not head_bad and seen_name == 1 and seen_scan == 1 and seen_time == 1
        if not good:
            o = base  # none of its bytes
        out_ends[i] = o
        start = end


class Packed(NamedTuple):
    """One recorded JSON object read by :func:`json_as_msgpack`."""

    data: bytes  # msgpack.packb(json.loads(payload)), byte for byte
    # (scanner, scan_s, time_s) of the top-level object, as float(json's value) for the times,
    # when each is there once, a string and two numbers; else None
    head: tuple[str, float, float] | None


class AllRead(list[Packed | None]):
    """:func:`json_as_msgpack`'s list when every payload was read with its head (the usual
    batch: then none needs ``json``, and its reader need not look at each)."""

    __slots__ = ()


_new_packed = tuple.__new__  # (Packed(data, head) without its Python-level __new__)


def json_as_msgpack(payloads: Sequence[bytes]) -> list[Packed | None]:
    """For each JSON payload, ``msgpack.packb(json.loads(payload))`` and the head replay reads
    (:class:`Packed`) when the payload is in the plain subset the compiled pass takes (the
    module docstring; every record the recorder writes), else None (decode that one with
    ``json``: it reads any JSON, or raises). One pass over all of them; an :class:`AllRead`
    list when every one was read with its head."""
    k = len(payloads)
    if not k:
        return AllRead()
    joined = b"".join(payloads)
    text = np.frombuffer(joined, np.uint8)
    ends = np.cumsum(np.fromiter(map(len, payloads), np.int64, k))
    out = np.empty(3 * text.shape[0] + 16 * k, np.uint8)
    out_ends = np.empty(k, np.int64)
    taken = np.empty(k, np.bool_)
    head_name = np.zeros((k, 2), np.int64)
    head_times = np.zeros((k, 2), np.float64)
    head_ok = np.empty(k, np.bool_)
    stack = np.empty((_MAX_DEPTH, 3), np.int64)
    _json_msgpack_kernel(
        text, ends, _EXACT_POWERS_OF_TEN, out, out_ends, taken, head_name, head_times, head_ok,
        stack,
    )  # fmt: skip
    packed = out[: int(out_ends[-1])].tobytes()
    b_list: list[int] = out_ends.tolist()
    a_list = [0, *b_list[:-1]]
    # (the columns as lists: one list each, not one per payload)
    name_at, name_len = head_name.T.tolist()
    scan_s, time_s = head_times.T.tolist()
    raw_names = [joined[s : s + n] for s, n in zip(name_at, name_len, strict=True)]
    # (one scanner or a few: each decoded once; the kernel's strings are printable ASCII)
    decoded = {raw: raw.decode("ascii") for raw in set(raw_names)}
    names = map(decoded.__getitem__, raw_names)
    if head_ok.all():  # every one taken with its head: no test per payload
        return AllRead(
            _new_packed(Packed, (packed[a:b], (name, t0, t1)))
            for a, b, name, t0, t1 in zip(a_list, b_list, names, scan_s, time_s, strict=True)
        )
    result: list[Packed | None] = []
    for a, b, ok, has_head, name, t0, t1 in zip(
        a_list, b_list, taken.tolist(), head_ok.tolist(), names, scan_s, time_s, strict=True
    ):
        if not ok:
            result.append(None)
        elif not has_head:
            result.append(Packed(packed[a:b], None))
        else:
            result.append(Packed(packed[a:b], (name, t0, t1)))
    return result


@kernel("int64(Bytes(uint8, 1, 'C', readonly=True), int64)")
def _msgpack_item_end_kernel(data: bytes, pos: int) -> int:  # pragma: no cover
    """Where the msgpack item at ``data[pos]`` (msgpack bytes) ends (nested arrays and maps
    whole), or -1 when it runs past the end or is of a type this does not read (the ext types,
    0xc1). Every other type's size is in its first bytes: no value is decoded."""
    n = len(data)
    remaining = 1  # items still to step over (a container adds its own)
    while remaining > 0:
        if pos >= n:
            return -1
        b = data[pos]
        if b <= 0x7F or b >= 0xE0:  # positive, negative fixint
            pos += 1
        elif b <= 0x8F:  # fixmap
            remaining += 2 * (b & 0x0F)
            pos += 1
        elif b <= 0x9F:  # fixarray
            remaining += b & 0x0F
            pos += 1
        elif b <= 0xBF:  # fixstr
            pos += 1 + (b & 0x1F)
        elif b == 0xC0 or b == 0xC2 or b == 0xC3:  # nil, false, true
            pos += 1
        elif b == 0xC4 or b == 0xD9:  # bin8, str8
            if pos + 1 >= n:
                return -1
            pos += 2 + data[pos + 1]
        elif b == 0xC5 or b == 0xDA or b == 0xDC or b == 0xDE:  # bin16 str16 array16 map16
            if pos + 2 >= n:
                return -1
            size = (int(data[pos + 1]) << 8) | int(data[pos + 2])
            if b == 0xDC:
                remaining += size
                pos += 3
            elif b == 0xDE:
                remaining += 2 * size
                pos += 3
            else:
                pos += 3 + size
        elif b == 0xC6 or b == 0xDB or b == 0xDD or b == 0xDF:  # bin32 str32 array32 map32
            if pos + 4 >= n:
                return -1
            size = (
                (int(data[pos + 1]) << 24) | (int(data[pos + 2]) << 16)
                | (int(data[pos + 3]) << 8) | int(data[pos + 4])
            )  # fmt: skip
            if b == 0xDD:
                remaining += size
                pos += 5
            elif b == 0xDF:
                remaining += 2 * size
                pos += 5
            else:
                pos += 5 + size
        elif b == 0xCA:  # float 32
            pos += 5
        elif b == 0xCB:  # float 64
            pos += 9
        elif b == 0xCC or b == 0xD0:  # uint8, int8
            pos += 2
        elif b == 0xCD or b == 0xD1:
            pos += 3
        elif b == 0xCE or b == 0xD2:
            pos += 5
        elif b == 0xCF or b == 0xD3:
            pos += 9
        else:  # 0xc1 (never used), the ext types
            return -1
        remaining -= 1
    return pos if pos <= n else -1


class LazyRecords(Sequence[dict[str, Any]]):
    """Records (JSON-ready dicts), each held as the dict or in a form still to be decoded
    (:meth:`_decoded`: a subclass's), decoded when first read, then kept. Reads as a list of
    the dicts would (len, index, slice, iterate, == a list)."""

    __slots__ = ("_items",)

    def __init__(self, items: Iterable[Any] = ()) -> None:
        self._items: list[Any] = list(items)

    @abstractmethod
    def _decoded(self, item: Any) -> dict[str, Any] | None:
        """The record held as ``item``, or None when it is a dict already."""

    def append(self, record: dict[str, Any]) -> None:
        self._items.append(record)

    def __len__(self) -> int:
        return len(self._items)

    @overload
    def __getitem__(self, index: int) -> dict[str, Any]: ...

    @overload
    def __getitem__(self, index: slice) -> list[dict[str, Any]]: ...

    def __getitem__(self, index: int | slice) -> dict[str, Any] | list[dict[str, Any]]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self._items)))]
        item = self._items[index]
        record = self._decoded(item)
        if record is None:
            assert isinstance(item, dict)
            return item
        self._items[index] = record
        return record

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for i in range(len(self._items)):
            yield self[i]

    def __eq__(self, other: object) -> bool:
        if isinstance(other, LazyRecords | list):
            return list(self) == list(other)
        return NotImplemented

    # mutable, as a list
    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"{type(self).__name__}({list(self)!r})"


class PackedRecords(LazyRecords):
    """Records each held as the dict or as its ``msgpack.packb`` bytes, decoded
    (``msgpack.unpackb``: the same dict, item for item and bit for bit, for what the pipeline's
    records hold: dicts, lists, str, int, float, bool, None) when first read: replay's
    decisions, most never read as dicts."""

    __slots__ = ()

    def append_packed(self, data: bytes) -> None:
        """A record as its msgpack bytes (a map at the top)."""
        self._items.append(data)

    def _decoded(self, item: Any) -> dict[str, Any] | None:
        if type(item) is bytes:
            record: dict[str, Any] = msgpack.unpackb(item)
            return record
        return None
