"""The client's init sequence, retries and streaming against a scripted in-memory peer.

Everything here runs on virtual time (conftest.VirtualTimeLoop, chosen by conftest's
pytest_asyncio_loop_factories hook): the peer is in memory, so the
timeouts under test (60 ms ACK windows, scan timeouts, reconnect backoff) hold exactly however
loaded the machine is, and exact counts (requests sent, timeouts) cannot be upset by a process
that was not scheduled in time.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from companion.errors import (
    ConfigError,
    SensorRejectedError,
    SensorTimeoutError,
    TransportClosedError,
)
from drivers.lms2xx.client import Lms2xxClient
from drivers.lms2xx.client_options import Lms2xxOptions
from drivers.lms2xx.constants import MODE_CONTINUOUS_ALL, MODE_ON_REQUEST
from drivers.lms2xx.lms_config import LmsConfig
from drivers.lms2xx.requests import (
    OperatingModeRequest,
    StatusRequest,
    VariantRequest,
    WriteConfigRequest,
)
from drivers.lms2xx.scan import Scan, SpecialValue

from .conftest import take  # type: ignore[import-not-found]

pytestmark = pytest.mark.timeout(30)


def make_client(factory: Any, options: Lms2xxOptions, **kw: Any) -> Lms2xxClient:
    """A client whose deadlines use the loop's (virtual) clock, like its sleeps."""
    kw.setdefault("clock", asyncio.get_running_loop().time)
    return Lms2xxClient(factory, options, **kw)


Make = Callable[..., Any]
FAST: dict[str, Any] = {
    "host_latency_s": 0.02,
    "scan_timeout_s": 0.5,
    "reconnect_initial_s": 0.01,
    "reconnect_max_s": 0.05,
}


def opts(**kw: Any) -> Lms2xxOptions:
    return Lms2xxOptions(**{**FAST, **kw})


def seq(scan: Scan, unit_m: float = 0.01) -> int:
    return round(float(scan.ranges_m[0]) / unit_m)


async def test_this_module_runs_on_virtual_time() -> None:
    # If the loop-factory hook ever stops applying, the tests below would silently run on real
    # time again (and could flake under load): say so here instead.
    from .conftest import VirtualTimeLoop

    loop = asyncio.get_running_loop()
    assert isinstance(loop, VirtualTimeLoop)
    t0 = loop.time()
    await asyncio.sleep(5.0)
    assert loop.time() - t0 == pytest.approx(5.0, abs=1e-6)


async def test_init_switches_baud_and_streams_scans(make_rig: Make) -> None:
    rig = make_rig()
    client = make_client(rig.factory, opts(target_baud=38400))
    info = await client.connect()
    assert info.found_baud == 9600 and info.baud == 38400
    assert rig.state.baud == 38400 and rig.sensor.end.baud == 38400
    assert info.device_type.startswith("LMS291")
    assert (info.angle_deg, info.resolution_cdeg, info.unit) == (180, 50, "cm")
    assert not info.config_written and rig.sensor.eeprom_writes == 0
    # already 180/0.5: no variant request
    assert not any(isinstance(r, VariantRequest) for r in rig.sensor.requests)
    scans = await take(client, 4)
    assert [seq(s) for s in scans] == rig.sensor.sent_seq[: len(scans)]
    s = scans[1]
    assert s.ranges_m.shape == (361,) and s.unit == "cm"
    assert s.ranges_m[5] == pytest.approx(5.0)
    assert s.codes[1] == SpecialValue.NO_ECHO and np.isnan(s.ranges_m[1])
    assert s.angles_rad[180] == pytest.approx(np.pi / 2)
    await client.close()
    last = rig.sensor.requests[-1]
    assert isinstance(last, OperatingModeRequest) and last.mode == MODE_ON_REQUEST
    assert client.health.scans >= 4 and not client.health.connected


async def test_finds_unknown_start_rate(make_rig: Make) -> None:
    rig = make_rig(state={"baud": 500000})
    async with make_client(rig.factory, opts(target_baud=500000)) as client:
        assert client.info is not None
        assert client.info.found_baud == 500000
        # the wrong-rate attempts arrived as garbage, never as a request
        assert isinstance(rig.sensor.requests[0], StatusRequest)
        assert rig.sensor.codec.stats.discarded_bytes > 0
        scans = await take(client, 2)
        assert len(scans) == 2


async def test_known_rate_is_tried_first(make_rig: Make) -> None:
    rig = make_rig(state={"baud": 19200}, host_baud=9600)
    async with make_client(rig.factory, opts(baud=19200, target_baud=None)) as client:
        assert client.info is not None and client.info.found_baud == 19200
        assert rig.sensor.codec.stats.discarded_bytes == 0  # no garbage: first try was right


async def test_variant_and_unit_written_once(make_rig: Make) -> None:
    rig = make_rig()
    o = opts(angle_deg=100, resolution_cdeg=25, unit="mm", target_baud=None)
    async with make_client(rig.factory, o) as client:
        assert client.info is not None and client.info.config_written
        scans = await take(client, 2)
    assert rig.sensor.eeprom_writes == 1
    assert rig.state.config.unit == "mm"
    writes = [r for r in rig.sensor.requests if isinstance(r, WriteConfigRequest)]
    assert len(writes) == 1 and writes[0].config.unit_code == 1
    assert scans[0].unit == "mm" and scans[0].ranges_m.shape == (401,)
    assert scans[0].ranges_m[5] == pytest.approx(0.5)
    assert np.rad2deg(scans[0].angles_rad[0]) == pytest.approx(40.0)
    # a second start finds the configuration right and does not write the EEPROM again
    async with make_client(rig.factory, o) as client2:
        assert client2.info is not None and not client2.info.config_written
    assert rig.sensor.eeprom_writes == 0 and rig.sensors[0].eeprom_writes == 1


async def test_measuring_mode_difference_triggers_write(make_rig: Make) -> None:
    rig = make_rig(state={"config": LmsConfig(measuring_mode=0x00)})
    async with make_client(rig.factory, opts(measuring_mode=0x03, target_baud=None)) as c:
        assert c.info is not None and c.info.measuring_mode == 0x03
    assert rig.state.config.measuring_mode == 0x03


async def test_nak_is_retried_after_a_wait(make_rig: Make) -> None:
    rig = make_rig(script={"nak_requests": {0, 2}})
    async with make_client(rig.factory, opts(target_baud=None)) as client:
        assert client.health.naks == 2
        assert client.info is not None


async def test_missing_acks_do_not_stop_initialisation(make_rig: Make) -> None:
    rig = make_rig(script={"drop_acks": True})
    async with make_client(rig.factory, opts()) as client:
        assert client.info is not None and client.info.baud == 38400


async def test_reply_to_wrong_command_is_ignored(make_rig: Make) -> None:
    rig = make_rig(script={"wrong_reply_first": True})
    async with make_client(rig.factory, opts(target_baud=None)) as client:
        assert client.health.unexpected_replies >= 1
        assert client.info is not None
        assert client.info.device_type == "LMS291;S05 scripted"


async def test_sensor_silent_mid_initialisation_gives_clear_error(make_rig: Make) -> None:
    rig = make_rig(script={"silent_from": 2})  # answers status and type, then nothing
    client = make_client(rig.factory, opts(attempts=3))
    with pytest.raises(SensorTimeoutError, match=r"read configuration \(74h\).*3 attempts"):
        await client.connect()
    assert not client.health.connected
    assert len(rig.sensor.requests) == 2 + 3


async def test_no_sensor_names_all_rates(make_rig: Make) -> None:
    rig = make_rig(script={"silent_from": 0})
    client = make_client(rig.factory, opts(attempts=1))
    with pytest.raises(
        SensorTimeoutError,
        match=r"no answer at 9600/19200/38400/500000 baud on memory:host: check power, cable, "
        r"RS-232 vs RS-422",
    ):
        await client.connect()


async def test_variant_rejected(make_rig: Make) -> None:
    rig = make_rig(script={"reject_variant": True})
    with pytest.raises(SensorRejectedError, match="rejected variant 100 deg"):
        await make_client(rig.factory, opts(angle_deg=100)).connect()


def test_options_refuse_impossible_variant() -> None:
    with pytest.raises(ConfigError, match=r"180 deg at 0\.25"):
        Lms2xxOptions(angle_deg=180, resolution_cdeg=25)
    with pytest.raises(ConfigError, match="115200"):
        Lms2xxOptions(target_baud=115200)


async def test_crc_failures_are_never_scans(make_rig: Make) -> None:
    rig = make_rig(script={"corrupt_scans": {2, 5, 6}})
    async with make_client(rig.factory, opts(target_baud=None)) as client:
        scans = await take(client, 8)
        got = [seq(s) for s in scans]
        assert not {2, 5, 6} & set(got)
        assert got == rig.sensor.sent_seq[:8]  # every good frame, in order
        assert client.health.crc_failures >= 3


async def test_disconnect_reconnects_and_resumes(make_rig: Make) -> None:
    rig = make_rig(script={"hang_up_after_scans": 3}, next_scripts=[{}])
    async with make_client(rig.factory, opts()) as client:
        scans = await take(client, 8)
        assert len(scans) == 8
        health = client.health
        assert health.reconnects == 1
        assert "link lost" in (health.last_error or "")
        assert len(rig.sensors) == 2
        # the second link found the sensor still at the rate the first one set
        assert rig.sensors[1].requests[0] == StatusRequest()
        assert rig.sensors[1].codec.stats.discarded_bytes == 0


async def test_reconnect_gives_up_after_max_attempts(make_rig: Make) -> None:
    rig = make_rig(
        script={"hang_up_after_scans": 2},
        next_scripts=[{"silent_from": 0}, {"silent_from": 0}],
    )
    client = make_client(rig.factory, opts(attempts=1, max_reconnect_attempts=2))
    await client.connect()
    with pytest.raises(SensorTimeoutError, match="no answer at"):
        await take(client, 10)
    assert client.health.reconnects == 1 and not client.health.connected


async def test_request_while_streaming_survives_cut_frame(make_rig: Make) -> None:
    rig = make_rig()
    async with make_client(rig.factory, opts(target_baud=None)) as client:
        await client.start_streaming()
        status = await client.status()
        assert status.operating_mode == MODE_CONTINUOUS_ALL
        scans = await take(client, 3)
        assert len(scans) == 3
        assert rig.sensor.codec.stats.telegrams > 0
        assert client.health.discarded_bytes >= 40  # the cut frame


async def test_timestamps_come_from_injected_clock(make_rig: Make) -> None:
    rig = make_rig()

    loop = asyncio.get_running_loop()

    def clock() -> float:
        return 1_000_000.0 + loop.time()

    async with make_client(rig.factory, opts(target_baud=None), clock=clock) as client:
        scans = await take(client, 3)
    assert all(s.received_s > 1_000_000.0 for s in scans)
    assert scans[0].received_s < scans[1].received_s < scans[2].received_s
    assert client.health.last_scan_s is not None and client.health.last_scan_s >= 1e6


async def test_write_after_close_raises_closed(make_rig: Make) -> None:
    rig = make_rig()
    host = rig.factory()
    await host.close()
    with pytest.raises(TransportClosedError):
        await host.write(b"x")


async def test_link_lost_while_idle_recovers_on_scans(make_rig: Make) -> None:
    rig = make_rig(next_scripts=[{}])
    async with make_client(rig.factory, opts(target_baud=None)) as client:
        rig.sensor.end.hang_up()
        scans = await take(client, 2)
        assert len(scans) == 2 and client.health.reconnects == 1
        assert len(rig.sensors) == 2


async def test_sensor_restart_while_streaming_is_recovered(make_rig: Make) -> None:
    # At 9600 the host can read the 90h power-on string (at another rate it is garbage and the
    # scan timeout catches the restart instead).
    rig = make_rig(script={"power_on_after_scans": 3}, next_scripts=[{}])
    async with make_client(rig.factory, opts(target_baud=None, scan_timeout_s=20.0)) as client:
        scans = await take(client, 6)  # the long scan timeout: the 90h itself must trigger it
        assert len(scans) == 6
        h = client.health
        assert h.reconnects == 1 and "restarted" in (h.last_error or "")
        assert h.timeouts == 0


async def test_replies_nobody_waits_for_are_not_queued() -> None:
    # Review finding 11: every ACK/NAK byte and non-B0 telegram was queued while streaming and
    # drained only by the next request, so hours of streaming grew the queue without bound.
    from drivers.lms2xx.client_link import Lms2xxLink
    from drivers.lms2xx.client_options import LinkHealth
    from drivers.lms2xx.codec import Lms2xxCodec
    from drivers.lms2xx.constants import ACK, NAK
    from drivers.lms2xx.replies import encode_status_reply, encode_type_reply
    from drivers.lms2xx.status_block import StatusReply
    from drivers.lms2xx.transport import memory_pair

    host, device = memory_pair()
    codec, health = Lms2xxCodec(role="host"), LinkHealth()
    link = Lms2xxLink(
        host,
        opts(),
        codec=codec,
        health=health,
        clock=asyncio.get_running_loop().time,
        sleep=asyncio.sleep,
        sensor_baud=9600,
    )
    link.start()
    try:
        device.write_nowait(
            bytes([ACK]) * 1000 + encode_type_reply("stray") * 50 + bytes([NAK]) * 3
        )
        while codec.stats.telegrams < 50 or codec.stats.naks < 3:
            await asyncio.sleep(0)
        assert link.pending_replies == 0
        assert health.unexpected_replies == 50
        assert health.naks == 3  # counted as they arrive, even with no request waiting

        async def answer() -> None:
            await device.read()  # the status request
            device.write_nowait(
                bytes([ACK]) * 200 + encode_status_reply(StatusReply.for_baud(9600))
            )

        answering = asyncio.get_running_loop().create_task(answer())
        status = await link.status()
        await answering
        assert status.baud == 9600
        assert link.pending_replies == 0  # the ACKs that came with it are gone with the request
    finally:
        await link.close()
