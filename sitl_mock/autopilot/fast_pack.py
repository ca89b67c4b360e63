"""MAVLink 2 framing of the mock's messages, byte for byte what pymavlink's ``msg.pack`` makes.

pymavlink packs a message through a header object and a CRC computed byte by byte in Python;
the mock vehicle streams ~120 telemetry messages a simulated second, so ``sim --fast`` spent a
good part of its simulator time there. Here the payload goes through the message class's own
``struct`` (the same wire order and formats) and the frame through
:func:`companion.autopilot.session.frame_v2` (C-speed CRC with the message's crc_extra).
Signed links keep pymavlink's path: the signature needs its link state.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.autopilot.session import frame_v2


@dataclass(frozen=True, slots=True)
class _Layout:
    """A message class's payload: its struct and, in wire order, (attribute, array length or 0).

    A char array is one bytes value to struct ("16s"), pymavlink's raw ``_<name>_raw``
    attribute; other arrays one value per item."""

    packer: struct.Struct
    fields: tuple[tuple[str, int], ...]


_LAYOUTS: dict[type, _Layout] = {}


def _layout(cls: type) -> _Layout:
    layout = _LAYOUTS.get(cls)
    if layout is None:
        types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))  # type: ignore[attr-defined]
        fields = tuple(
            (f"_{name}_raw", 0) if types[name] == "char" else (name, int(n))
            for name, n in zip(
                cls.ordered_fieldnames,  # type: ignore[attr-defined]
                cls.array_lengths,  # type: ignore[attr-defined]
                strict=True,
            )
        )
        layout = _Layout(cls.unpacker, fields)  # type: ignore[attr-defined]
        _LAYOUTS[cls] = layout
    return layout


def pack_message(mav: mavlink.MAVLink, msg: Any) -> bytes:
    """``msg.pack(mav)``, faster: the same bytes (MAVLink 2, the link's seq and ids)."""
    if mav.signing.sign_outgoing:
        return bytes(msg.pack(mav))
    layout = _layout(type(msg))
    values: list[Any] = []
    for name, n in layout.fields:
        v = getattr(msg, name)
        if n:
            values.extend(v[:n])
        else:
            values.append(v)
    payload = layout.packer.pack(*values)
    return frame_v2(
        msg.get_msgId(),
        msg.crc_extra,
        payload,
        seq=mav.seq,
        system_id=mav.srcSystem,
        component_id=mav.srcComponent,
    )
