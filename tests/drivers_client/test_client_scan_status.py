"""What the client does with a scan's status byte, and with a measuring mode it cannot decode.

Scans the scanner itself flags as erroneous, fatal or implausible are withheld (counted, logged
at most once a second, never yielded); pollution, the restart bit and a warning severity are
logged the same way but the scan is used; a good scan after flagged ones is delivered. A sensor
set to a measuring mode the driver cannot decode is refused at connect, unless the options name
a mode to write. Runs on virtual time (conftest.VirtualTimeLoop) like test_client_init.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from companion.errors import SensorError
from drivers.lms2xx.client import Lms2xxClient
from drivers.lms2xx.client_link import REPEAT_LOG_INTERVAL_S, Lms2xxLink
from drivers.lms2xx.client_options import LinkHealth, Lms2xxOptions
from drivers.lms2xx.codec import Lms2xxCodec
from drivers.lms2xx.constants import MODE_CONTINUOUS_ALL, STATUS_OK
from drivers.lms2xx.lms_config import LmsConfig
from drivers.lms2xx.replies import encode_measured_values
from drivers.lms2xx.requests import OperatingModeRequest, WriteConfigRequest
from drivers.lms2xx.scan import Scan
from drivers.lms2xx.status_byte import (
    WITHHELD_BY_STATUS,
    scan_withheld,
    scan_worth_a_warning,
    status_brief,
    status_in_words,
)
from drivers.lms2xx.transport import memory_pair

from .conftest import take  # type: ignore[import-not-found]

pytestmark = pytest.mark.timeout(30)

Make = Callable[..., Any]
FAST: dict[str, Any] = {
    "host_latency_s": 0.02,
    "scan_timeout_s": 0.5,
    "reconnect_initial_s": 0.01,
    "reconnect_max_s": 0.05,
    "target_baud": None,
}
SCAN_PERIOD_S = 0.004  # the scripted sensor's (conftest.Script)


def _bare_link(host: Any, health: LinkHealth, clock: Callable[[], float]) -> Lms2xxLink:
    """A host-side link on ``host`` with default options (no client around it)."""
    return Lms2xxLink(
        host,
        Lms2xxOptions(),
        codec=Lms2xxCodec(role="host"),
        health=health,
        clock=clock,
        sleep=asyncio.sleep,
        sensor_baud=9600,
    )


LINK_LOGGER = "drivers.lms2xx.client_link"


def make_client(factory: Any, **options: Any) -> Lms2xxClient:
    clock = asyncio.get_running_loop().time
    return Lms2xxClient(factory, Lms2xxOptions(**{**FAST, **options}), clock=clock)


def seq(scan: Scan) -> int:
    return round(float(scan.ranges_m[0]) / 0.01)  # the scripted sensor's number, in cm


def link_lines(caplog: pytest.LogCaptureFixture, text: str) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.name == LINK_LOGGER and text in r.getMessage()]


# -- the status byte ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("status", "withheld", "warned"),
    [
        (0x10, False, False),  # the usual: ok, LMS type 6
        (0x11, False, False),  # info
        (0x12, False, True),  # warning
        (0x13, True, False),  # error
        (0x14, True, False),  # fatal
        (0x17, True, False),  # severity 7: not defined by the manuals, not trusted
        (0x50, True, False),  # implausible measured values
        (0x90, False, True),  # pollution (dirty front screen)
        (0x30, False, True),  # restart bit
        (0x47, True, False),
    ],
)
def test_status_byte_verdicts(status: int, withheld: bool, warned: bool) -> None:
    assert scan_withheld(status) is withheld
    assert WITHHELD_BY_STATUS[status] is withheld
    if not withheld:
        assert scan_worth_a_warning(status) is warned


def test_status_in_words() -> None:
    assert status_in_words(0x10) == "ok"
    assert status_in_words(0x53) == "error, implausible measured values"
    assert status_in_words(0x47) == "severity 7 (undefined), implausible measured values"
    assert status_in_words(0xB4) == "fatal, pollution (dirty front screen), restart bit set"


def test_status_brief_names_why_a_scan_was_withheld() -> None:
    assert status_brief(0x13) == "error 0x13"
    assert status_brief(0x53) == "error 0x53"  # (the severity first)
    assert status_brief(0x14) == "fatal 0x14"
    assert status_brief(0x17) == "undefined 0x17"
    assert status_brief(0x50) == "implausible 0x50"
    # every withheld byte gets a word, short enough for a STATUSTEXT's end
    briefs = [status_brief(s) for s in range(256) if WITHHELD_BY_STATUS[s]]
    assert all(not b.startswith("status") and len(b) <= 16 for b in briefs)


# -- withheld and warned scans --------------------------------------------------------------------
async def test_flagged_scans_are_withheld_and_counted(
    make_rig: Make, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="drivers.lms2xx")
    flagged = {2: 0x13, 3: 0x14, 4: 0x50, 5: 0x47, 9: 0x17}
    rig = make_rig(script={"scan_statuses": flagged})
    async with make_client(rig.factory) as client:
        scans = await take(client, 10)
        health = client.health
    got = [seq(s) for s in scans]
    assert not set(flagged) & set(got)
    # every scan not flagged is delivered, in order: nothing valid lost
    assert got == [n for n in rig.sensor.sent_seq if n not in flagged][:10]
    assert all(s.status == STATUS_OK for s in scans)
    assert health.withheld_scans == len(flagged)
    assert health.last_flagged_status == 0x17
    assert health.warned_scans == 0 and health.reconnects == 0
    lines = link_lines(caplog, "from perception")
    assert lines and all(r.levelno == logging.WARNING for r in lines)
    assert "error (status 0x13)" in lines[0].getMessage()
    assert any("implausible measured values (status 0x47)" in r.getMessage() for r in lines)
    assert link_lines(caplog, "scans usable again")  # said once the good scans came back


async def test_review_statuses_are_not_delivered() -> None:
    # the reviewer's reproduction (link_test.py): only the 0x10 scan may come out of the link
    host, device = memory_pair()
    health = LinkHealth()
    link = _bare_link(host, health, asyncio.get_running_loop().time)
    link.start()
    link.route_scans = link.streaming = True
    words = np.full(361, 500, np.uint16)
    try:
        for status in (0x47, 0xFF, 0x64, 0x10, 0x34):
            device.write_nowait(encode_measured_values(words, unit="cm", status=status))
        first = await link.next_scan(0.5)
        assert isinstance(first, Scan) and first.status == 0x10
        assert await link.next_scan(0.5) is None
        assert health.withheld_scans == 4 and health.scans == 1
    finally:
        await link.close()


async def test_polluted_scans_are_used_with_a_warning(
    make_rig: Make, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="drivers.lms2xx")
    warned = {1: 0x90, 2: 0x30, 3: 0x12}
    rig = make_rig(script={"scan_statuses": warned})
    async with make_client(rig.factory) as client:
        scans = await take(client, 6)
        health = client.health
    assert [seq(s) for s in scans] == rig.sensor.sent_seq[:6]
    assert {seq(s): s.status for s in scans if s.status != STATUS_OK} == warned
    assert health.warned_scans == 3 and health.withheld_scans == 0
    lines = link_lines(caplog, "they are used")
    assert len(lines) == 3 and all(r.levelno == logging.WARNING for r in lines)
    assert "pollution (dirty front screen) (status 0x90)" in lines[0].getMessage()


async def test_withheld_warning_is_throttled_and_good_scans_follow(
    make_rig: Make, caplog: pytest.LogCaptureFixture
) -> None:
    # 3 s of implausible scans (750 of them, longer than the 0.5 s scan timeout), then good ones
    caplog.set_level(logging.INFO, logger="drivers.lms2xx")
    n_flagged = round(3.0 / SCAN_PERIOD_S)
    rig = make_rig(script={"scan_statuses": dict.fromkeys(range(n_flagged), 0x50)})
    async with make_client(rig.factory) as client:
        scans = await take(client, 5)
        health = client.health
    assert [seq(s) for s in scans] == list(range(n_flagged, n_flagged + 5))
    assert health.withheld_scans == n_flagged
    # the sensor kept streaming: no reconnect, no timeout, however long nothing was usable
    assert health.reconnects == 0 and health.timeouts == 0
    lines = link_lines(caplog, "from perception")
    assert 3 <= len(lines) <= 4  # once a second, not 75 a second
    assert lines[0].getMessage().startswith("memory:host: withheld 1 scan(s) from perception")
    # each line counts the scans it stands for: together, every one withheld
    counts = [int(r.getMessage().split("withheld ")[1].split(" ")[0]) for r in lines]
    assert sum(counts) <= n_flagged and counts[1] > 100
    assert len(link_lines(caplog, "scans usable again")) == 1


# -- measuring mode -------------------------------------------------------------------------------
async def test_unsupported_measuring_mode_is_refused_at_connect(make_rig: Make) -> None:
    # a unit to change as well: the refusal comes before any EEPROM write
    rig = make_rig(state={"config": LmsConfig(measuring_mode=0x07)})
    client = make_client(rig.factory, unit="mm")
    with pytest.raises(SensorError, match=r"measuring mode 07h") as refused:
        await client.connect()
    assert "set measuring_mode" in str(refused.value)
    assert rig.sensor.eeprom_writes == 0
    assert not any(isinstance(r, WriteConfigRequest) for r in rig.sensor.requests)
    started = [
        r
        for r in rig.sensor.requests
        if isinstance(r, OperatingModeRequest) and r.mode == MODE_CONTINUOUS_ALL
    ]
    assert not started and not client.health.connected


async def test_configured_measuring_mode_replaces_an_unsupported_one(make_rig: Make) -> None:
    rig = make_rig(state={"config": LmsConfig(measuring_mode=0x07)})
    async with make_client(rig.factory, measuring_mode=0x00) as client:
        assert client.info is not None and client.info.measuring_mode == 0x00
        assert client.info.config_written
        scans = await take(client, 3)
    assert rig.state.config.measuring_mode == 0x00 and len(scans) == 3


async def test_undecodable_telegrams_are_warned_of_throttled(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, logger="drivers.lms2xx")
    host, device = memory_pair()
    now_s = [100.0]
    health = LinkHealth()
    link = _bare_link(host, health, lambda: now_s[0])
    link.start()
    link.route_scans = link.streaming = True
    link.measuring_mode = 0x07  # (what init refuses now; the link must still not flood the log)
    frame = encode_measured_values(np.full(361, 500, np.uint16), unit="cm")
    try:
        device.write_nowait(frame * 100)
        while health.skipped_telegrams < 100:
            await asyncio.sleep(0)
        now_s[0] += REPEAT_LOG_INTERVAL_S
        device.write_nowait(frame)
        while health.skipped_telegrams < 101:
            await asyncio.sleep(0)
    finally:
        await link.close()
    lines = link_lines(caplog, "skipped")
    assert [r.levelno for r in lines] == [logging.WARNING, logging.WARNING]
    assert "skipped 1 " in lines[0].getMessage() and "skipped 100 " in lines[1].getMessage()
    assert "measuring mode 0x07" in lines[0].getMessage()
    assert health.scans == 0
