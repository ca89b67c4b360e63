"""cancel_command() and set_keepalive() on both backends: in memory, then against the mock
vehicle over real UDP (review findings 1 and 7 of the daemon)."""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np
import pytest

from companion.autopilot import LinkSettings, MemoryTransport, TakeoverPhase, TakeoverTimings
from companion.autopilot.mavlink_link import PymavlinkLink
from companion.config import AutopilotConfig, HealthConfig
from companion.errors import ConfigError
from sitl_mock.autopilot import PX4, MockVehicle, VehicleConfig

from .mockrig import command_for, rig, wait_until
from .test_ap_link_faults import FakeMavsdk, parse, setpoint_frame
from .test_ap_mock_udp import setpoints, tap_setpoints
from .test_ap_session import PX4_MISSION
from .test_ap_transports_fast import SimClock, advance

pytestmark = pytest.mark.timeout(40)

SPT = "SET_POSITION_TARGET_LOCAL_NED"


# -- settings --------------------------------------------------------------------------------
def test_command_hold_is_capped_at_half_a_second() -> None:
    assert LinkSettings(command_hold_s=0.5).command_hold_s == 0.5
    with pytest.raises(ConfigError, match="command_hold_s"):
        LinkSettings(command_hold_s=0.6)
    with pytest.raises(ConfigError, match=r"at most 0\.5"):
        LinkSettings.from_config(AutopilotConfig(), HealthConfig(command_hold_s=60.0))


# -- pymavlink, in memory on a simulated clock -------------------------------------------------
def px4_world(**kw: Any) -> tuple[PymavlinkLink, MockVehicle, SimClock, MemoryTransport]:
    clock = SimClock()
    ours, theirs = MemoryTransport.pair()
    vehicle = MockVehicle(
        VehicleConfig(PX4, armed_in_mission=True, start_position_ned_m=(0.0, 0.0, -10.0)),
        start_time_s=0.0,
    )
    vehicle.add_link("onboard")
    theirs.open_sync(lambda data: vehicle.receive("onboard", data))
    settings = LinkSettings(url="udpin:0.0.0.0:0", takeover=TakeoverTimings(holdoff_s=2.0), **kw)
    link = PymavlinkLink(settings, transport=ours, clock=clock, run_timer=False)
    return link, vehicle, clock, theirs


def received_setpoints(vehicle: MockVehicle, since_s: float) -> int:
    return len(vehicle.log.find(SPT, since_s=since_s))


async def test_cancel_command_stops_the_repeats_at_once_in_memory() -> None:
    link, v, clock, theirs = px4_world(command_hold_s=0.5)
    await link.connect()
    advance(link, v, clock, theirs, 1.5)  # the keep-alive: PX4 accepts OFFBOARD after ~1 s
    link.request_takeover()
    for _ in range(100):
        link.send_acceleration(np.array([0.0, 2.0, 0.0]))
        advance(link, v, clock, theirs, 0.05)
        if link.takeover_phase is TakeoverPhase.ACTIVE and v.mode.name == "OFFBOARD":
            break
    assert link.takeover_phase is TakeoverPhase.ACTIVE and v.mode.name == "OFFBOARD"
    # Without a cancel the last command is repeated (at 20 Hz, for command_hold_s) ...
    link.send_acceleration(np.array([0.0, 2.0, 0.0]))
    t0 = clock.t
    advance(link, v, clock, theirs, 0.2)
    assert received_setpoints(v, t0 + 1e-6) >= 2
    # ... with one, nothing more leaves, though the hold (0.5 s) has not run out.
    link.send_acceleration(np.array([0.0, 2.0, 0.0]))
    link.cancel_command()
    cancelled_s = clock.t
    advance(link, v, clock, theirs, 0.3)
    assert received_setpoints(v, cancelled_s + 1e-6) == 0
    assert link.takeover_phase is TakeoverPhase.ACTIVE  # the takeover itself goes on
    # A new command flows again.
    assert link.send_acceleration(np.array([0.0, 1.0, 0.0]))
    advance(link, v, clock, theirs, 0.1)
    got = v.log.find(SPT, since_s=cancelled_s + 1e-6)
    assert got and all(r.fields["afy"] == pytest.approx(1.0) for r in got)
    await link.close()


async def test_keepalive_follows_set_keepalive_and_sp_enable_in_memory() -> None:
    link, v, clock, theirs = px4_world()
    assert link.keepalive_enabled  # settings.px4_keepalive, the default
    await link.connect()
    advance(link, v, clock, theirs, 0.5)
    assert received_setpoints(v, 0.0) >= 5  # the zero stream in AUTO.MISSION
    link.set_keepalive(False)
    assert not link.keepalive_enabled
    t = clock.t
    advance(link, v, clock, theirs, 1.0)
    assert received_setpoints(v, t + 1e-6) == 0 and v.mode.name == "AUTO.MISSION"
    link.set_keepalive(True)
    t = clock.t
    advance(link, v, clock, theirs, 0.5)
    assert received_setpoints(v, t + 1e-6) >= 5
    link.parameters.set("SP_ENABLE", 0.0)  # a ground station switches self-protection off
    t = clock.t
    advance(link, v, clock, theirs, 1.0)
    assert received_setpoints(v, t + 1e-6) == 0
    link.parameters.set("SP_ENABLE", 1.0)
    t = clock.t
    advance(link, v, clock, theirs, 0.5)
    assert received_setpoints(v, t + 1e-6) >= 5
    await link.close()


async def test_keepalive_off_in_the_settings_can_be_enabled() -> None:
    link, v, clock, theirs = px4_world(px4_keepalive=False)
    assert not link.keepalive_enabled
    await link.connect()
    advance(link, v, clock, theirs, 0.5)
    assert received_setpoints(v, 0.0) == 0
    link.set_keepalive(True)
    advance(link, v, clock, theirs, 0.5)
    assert received_setpoints(v, 0.0) >= 5
    await link.close()


# -- MAVSDK, in memory (a fake offboard plugin; MAVSDK's own repeats fed to the wire filter) -----
def written_setpoints(f: FakeMavsdk, data: bytes) -> int:
    f.out.clear()
    f.link._write(data)
    return sum(m.get_type() == SPT for m in parse(f.out))


async def test_mavsdk_cancel_command_keeps_its_repeats_off_the_wire() -> None:
    f = FakeMavsdk(command_hold_s=0.5)
    await f.active()
    assert f.link.send_acceleration([1.0, 0.0, 0.0])
    assert written_setpoints(f, setpoint_frame(1.0)) == 1  # MAVSDK's repeat of the command
    f.link.send_acceleration([2.0, 0.0, 0.0])  # queued for MAVSDK, then cancelled
    f.link.cancel_command()
    f.offboard.calls.clear()
    await f.run_calls()
    assert "set" not in f.offboard.calls  # the queued command never reaches MAVSDK
    assert written_setpoints(f, setpoint_frame(1.0)) == 0  # nor its repeats the wire
    assert written_setpoints(f, setpoint_frame(0.0)) == 0  # in OFFBOARD: not a keep-alive
    assert f.link.takeover_phase is TakeoverPhase.ACTIVE
    assert f.link.send_acceleration([3.0, 0.0, 0.0])
    assert written_setpoints(f, setpoint_frame(3.0)) == 1


async def test_mavsdk_keepalive_follows_set_keepalive_and_sp_enable() -> None:
    f = FakeMavsdk()
    f.heartbeat(PX4_MISSION)
    link = f.link
    assert written_setpoints(f, setpoint_frame(0.0)) == 1  # the keep-alive, enabled by default
    link.set_keepalive(False)
    assert written_setpoints(f, setpoint_frame(0.0)) == 0
    while not link._calls.empty():
        link._calls.get_nowait()
    link._step(f.now[0])
    assert link._calls.empty()  # no zero setpoint handed to MAVSDK either
    link.set_keepalive(True)
    link._step(f.now[0])
    assert link._calls.qsize() == 1  # refreshed at once on re-enabling
    assert written_setpoints(f, setpoint_frame(0.0)) == 1
    link.parameters.set("SP_ENABLE", 0.0)
    assert written_setpoints(f, setpoint_frame(0.0)) == 0
    link.parameters.set("SP_ENABLE", 1.0)
    assert written_setpoints(f, setpoint_frame(0.0)) == 1


# -- against the mock vehicle over real UDP ----------------------------------------------------
@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
async def test_cancel_command_over_udp_no_setpoint_leaves(backend: str) -> None:
    async with rig("px4", backend, command_hold_s=0.5) as r:
        link, v = r.link, r.vehicle
        if hasattr(link, "wait_for_offboard_ready"):
            await link.wait_for_offboard_ready(5.0)
        await asyncio.sleep(1.1)  # PX4 wants about a second of setpoints first
        task = asyncio.create_task(command_for(link, [0.0, 1.0, 0.0], 8.0))
        assert await link.takeover(timeout_s=4.0)
        await wait_until(lambda: v.mode.name == "OFFBOARD", 2.0, "OFFBOARD")
        await asyncio.sleep(0.2)
        task.cancel()
        sent = tap_setpoints(link)
        link.send_acceleration([0.0, 1.0, 0.0])
        await asyncio.sleep(0.06)  # the command goes out (MAVSDK: from its call queue)
        link.cancel_command()
        cancelled_s, cancelled_vehicle_s = link.clock(), v.now_s
        # Without the cancel, the command would be repeated for another ~0.45 s (the hold).
        await asyncio.sleep(0.35)
        assert sent and sent[-1][0] <= cancelled_s  # on the link's tap: nothing after it
        assert link.takeover_phase is TakeoverPhase.ACTIVE
        # The mock's record: nothing arrived after the datagrams already under way.
        late = setpoints(v.log, since_s=cancelled_vehicle_s + 0.15)
        assert late == []
        assert setpoints(v.log, since_s=cancelled_vehicle_s - 0.3)  # it was streaming before
        link.send_acceleration([0.0, 1.0, 0.0])
        await wait_until(lambda: sent[-1][0] > cancelled_s, 1.0, "a new command to flow")


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
async def test_keepalive_disabled_over_udp_the_mock_gets_no_setpoints_in_auto(
    backend: str,
) -> None:
    async with rig("px4", backend) as r:
        link, v = r.link, r.vehicle
        if hasattr(link, "wait_for_offboard_ready"):
            await link.wait_for_offboard_ready(5.0)
        await wait_until(lambda: setpoints(v.log), 2.0, "the keep-alive (on by default)")
        link.set_keepalive(False)
        await asyncio.sleep(0.1)  # datagrams already on their way
        since_s = v.now_s
        await asyncio.sleep(1.2)  # MAVSDK would refresh its zero setpoint within 1 s
        assert v.mode.name == "AUTO.MISSION"
        assert setpoints(v.log, since_s=since_s) == []
        link.set_keepalive(True)
        await wait_until(
            lambda: setpoints(v.log, since_s=since_s), 2.0, "the keep-alive once re-enabled"
        )


@pytest.mark.parametrize(("personality", "level"), [("px4", "INFO"), ("ardupilot", "DEBUG")])
async def test_the_keepalive_switch_is_announced_only_where_it_acts(
    personality: str, level: str, caplog: pytest.LogCaptureFixture
) -> None:
    """The zero keep-alive is PX4's: switching it with an ArduPilot vehicle is said at debug
    level, not as an info line that suggests PX4 (a bench bring-up found the log misleading)."""
    from sitl_mock.autopilot import ARDUPILOT

    clock = SimClock()
    ours, theirs = MemoryTransport.pair()
    v = MockVehicle(
        VehicleConfig(PX4 if personality == "px4" else ARDUPILOT, armed_in_mission=True),
        start_time_s=0.0,
    )
    v.add_link("onboard")
    theirs.open_sync(lambda data: v.receive("onboard", data))
    link = PymavlinkLink(
        LinkSettings(url="udpin:0.0.0.0:0"), transport=ours, clock=clock, run_timer=False
    )
    await link.connect()
    advance(link, v, clock, theirs, 1.5)  # the vehicle heard: its kind known
    caplog.set_level("DEBUG", logger="companion.autopilot.session")
    link.set_keepalive(not link.session.keepalive_enabled)
    said = [r for r in caplog.records if "keep-alive" in r.getMessage()]
    assert [r.levelname for r in said] == [level]
