"""What a reply's status byte says about the scan it ends (PROTOCOL.md, "Status byte").

    bits 0-2  severity: 0 ok, 1 info, 2 warning, 3 error, 4 fatal
    bits 3-4  device type (10 = LMS type 6; ignored here)
    bit 5     restart          bit 6  implausible measured values          bit 7  pollution

A scan the scanner itself calls erroneous or fatal, or whose values it calls implausible, is
*withheld*: it must not reach perception, where it could make a track and a takeover. A scan
with a warning, the restart bit or the pollution bit (a dirty front screen) is still measured
and is used, but the condition is worth a warning in the log. The live link and replay decide
with the same table (:data:`WITHHELD_BY_STATUS`), so a replayed flight withholds the same scans.
"""

from __future__ import annotations

from .constants import STATUS_IMPLAUSIBLE, STATUS_POLLUTION, STATUS_RESTART, STATUS_SEVERITY_MASK

SEVERITY_WARNING = 2
SEVERITY_ERROR = 3
"""From this severity on a scan is withheld. 5..7 are not defined by the manuals: a scanner
sending one is not behaving as documented, so its scans are not trusted either."""
_SEVERITY_NAMES = ("ok", "info", "warning", "error", "fatal")

SCAN_STATUS_CONCERNS = STATUS_SEVERITY_MASK | STATUS_RESTART | STATUS_IMPLAUSIBLE | STATUS_POLLUTION
"""The bits a scan's status is read for; a status with none of them set (the usual 0x10) is a
plain good scan, so the hot path tests only this mask."""


def scan_withheld(status: int) -> bool:
    """Whether a scan with this status byte must not be used (error/fatal, or implausible)."""
    return (status & STATUS_SEVERITY_MASK) >= SEVERITY_ERROR or bool(status & STATUS_IMPLAUSIBLE)


def scan_worth_a_warning(status: int) -> bool:
    """Whether a used scan's status still says something is wrong: a warning severity, the
    restart bit or the pollution bit. (Info severity is not a problem.)"""
    return (status & STATUS_SEVERITY_MASK) == SEVERITY_WARNING or bool(
        status & (STATUS_RESTART | STATUS_POLLUTION)
    )


WITHHELD_BY_STATUS: tuple[bool, ...] = tuple(scan_withheld(s) for s in range(256))
""":func:`scan_withheld` of every status byte, for the per-scan paths (an index, not a call)."""


def status_in_words(status: int) -> str:
    """The severity and flag bits of a status byte, for a person: "error, implausible measured
    values", "pollution (dirty front screen)", "ok"."""
    severity = status & STATUS_SEVERITY_MASK
    words = []
    if severity:
        words.append(
            _SEVERITY_NAMES[severity]
            if severity < len(_SEVERITY_NAMES)
            else f"severity {severity} (undefined)"
        )
    if status & STATUS_IMPLAUSIBLE:
        words.append("implausible measured values")
    if status & STATUS_POLLUTION:
        words.append("pollution (dirty front screen)")
    if status & STATUS_RESTART:
        words.append("restart bit set")
    return ", ".join(words) or "ok"


def status_brief(status: int) -> str:
    """A withheld scan's status in a few characters, for a STATUSTEXT's end: the severity
    from error on, else the implausible flag, then the byte ("error 0x43", "implausible
    0x50")."""
    severity = status & STATUS_SEVERITY_MASK
    if severity >= SEVERITY_ERROR:
        word = _SEVERITY_NAMES[severity] if severity < len(_SEVERITY_NAMES) else "undefined"
    elif status & STATUS_IMPLAUSIBLE:
        word = "implausible"
    else:
        word = "status"
    return f"{word} 0x{status:02X}"
