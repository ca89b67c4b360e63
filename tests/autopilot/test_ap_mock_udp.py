"""Against the mock vehicle over real UDP: both personalities, both backends."""

from __future__ import annotations

import asyncio
import itertools
from pathlib import Path
from typing import Any

import pytest

from companion.autopilot import TakeoverPhase
from companion.autopilot.commands import CommandLong
from companion.autopilot.link import AutopilotLink
from companion.autopilot.mavlink_link import PymavlinkLink
from companion.autopilot.mavsdk_link import MavsdkLink
from sitl_mock.autopilot import MessageLog

from .mockrig import command_for, rig, wait_until

pytestmark = pytest.mark.timeout(40)

START_MODE = {"px4": "AUTO.MISSION", "ardupilot": "AUTO"}
CONTROL_MODE = {"px4": "OFFBOARD", "ardupilot": "GUIDED"}
PILOT_MODE = {"px4": "POSCTL", "ardupilot": "LOITER"}


def tap_setpoints(link: AutopilotLink) -> list[tuple[float, float, float]]:
    """(link time, afx, afy) of every SET_POSITION_TARGET_LOCAL_NED the link puts on the wire."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    parser: Any = mavlink.MAVLink(None)
    out: list[tuple[float, float, float]] = []

    def tap(direction: str, t: float, data: bytes) -> None:
        if direction != "out":
            return
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                out.append((t, m.afx, m.afy))

    link.add_tap(tap)
    return out


def setpoints(log: MessageLog, since_s: float = -1e9) -> list[dict[str, object]]:
    return [
        {"treatment": r.treatment, "reason": r.reason, **r.fields}
        for r in log.find("SET_POSITION_TARGET_LOCAL_NED", since_s=since_s)
    ]


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_takeover_commands_move_the_vehicle_and_hand_back_restores(
    personality: str, backend: str
) -> None:
    async with rig(personality, backend) as r:
        link, v = r.link, r.vehicle
        await link.wait_for_pose(5.0)
        st = link.state
        assert st is not None and st.mode_name == START_MODE[personality] and st.armed
        assert st.pose is not None and st.pose.position_ned_m[2] == pytest.approx(-10.0, abs=1.0)
        if hasattr(link, "wait_for_offboard_ready"):
            await link.wait_for_offboard_ready(5.0)
        if personality == "px4":
            await asyncio.sleep(1.1)  # PX4 wants about a second of setpoints first
        east0 = v.pose().position_ned_m[1]
        task = asyncio.create_task(command_for(link, [0.0, 3.0, 0.0], 6.0))
        ok = await link.takeover(timeout_s=4.0)
        assert ok, f"takeover failed in {link.takeover_phase}"
        assert v.mode.name == CONTROL_MODE[personality]
        await asyncio.sleep(1.2)
        assert v.pose().velocity_ned_m_s[1] > 1.0  # east, as commanded
        assert v.pose().position_ned_m[1] > east0 + 0.5
        task.cancel()
        assert await link.hand_back(timeout_s=4.0), f"hand-back ended in {link.takeover_phase}"
        assert v.mode.name == START_MODE[personality]
        st = link.state
        assert st is not None and st.mode_name == START_MODE[personality]
        names = [m for _, m in v.mode_history]
        if backend == "pymavlink":
            assert names[-2:] == [CONTROL_MODE[personality], START_MODE[personality]]
        else:  # MAVSDK's offboard.stop() passes through Hold first
            holds = {"AUTO.LOITER"} if personality == "px4" else {"LOITER", "BRAKE"}
            assert names[-3] == CONTROL_MODE[personality] and names[-2] in holds
            assert names[-1] == START_MODE[personality]
        # Every setpoint we sent was acceleration-only in LOCAL_NED; none was refused for its
        # frame or mask, and those sent in OFFBOARD/GUIDED were used.
        sent = setpoints(v.log)
        assert sent and all(s["coordinate_frame"] == 1 and s["type_mask"] == 3135 for s in sent)
        assert any(s["treatment"] == "accepted" for s in sent)
        assert not [s for s in sent if "frame" in str(s["reason"]) or "force" in str(s["reason"])]


@pytest.mark.parametrize(
    ("personality", "backend"),
    [("px4", "pymavlink"), ("ardupilot", "pymavlink"), ("px4", "mavsdk"), ("ardupilot", "mavsdk")],
)
async def test_pilot_mode_change_ends_takeover_at_the_next_heartbeat(
    personality: str, backend: str
) -> None:
    async with rig(personality, backend) as r:
        link, v = r.link, r.vehicle
        if hasattr(link, "wait_for_offboard_ready"):
            await link.wait_for_offboard_ready(5.0)
        if personality == "px4":
            await asyncio.sleep(1.1)
        task = asyncio.create_task(command_for(link, [1.0, 0.0, 0.0], 8.0))
        assert await link.takeover(timeout_s=4.0)
        phases_after_pilot_heartbeat: list[TakeoverPhase] = []
        session = link.session  # type: ignore[attr-defined]

        def watch(mode: object, _armed: bool, _now: float) -> None:
            if getattr(mode, "name", "") == PILOT_MODE[personality]:
                phases_after_pilot_heartbeat.append(link.takeover_phase)

        session.heartbeat_hooks.append(watch)
        changed_s = v.now_s
        v.set_mode(PILOT_MODE[personality])  # the pilot flips the mode switch
        await wait_until(lambda: phases_after_pilot_heartbeat, 3.0, "the pilot's heartbeat")
        # Already at the first heartbeat that shows the pilot's mode, the takeover is over.
        assert phases_after_pilot_heartbeat[0] is TakeoverPhase.HOLDOFF
        await asyncio.sleep(0.5)
        task.cancel()
        # No mode command after the pilot's change, and the pilot's mode stands.
        mode_cmds = [
            rec
            for rec in v.log.find("COMMAND_LONG", since_s=changed_s)
            if rec.fields["command"] == 176
        ]
        assert mode_cmds == []
        assert v.mode.name == PILOT_MODE[personality]
        # Hold-off: a new takeover is refused for now.
        assert not await link.takeover(timeout_s=0.5)
        assert link.takeover_phase is TakeoverPhase.HOLDOFF
        # Setpoints stopped at once: MAVSDK's own 20 Hz repeat of the last command is kept off
        # the wire too.
        late = setpoints(v.log, since_s=v.now_s - 0.3)
        assert all(s["afx"] == 0.0 for s in late)  # at most the zero keep-alive (PX4)


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_stopping_the_stream_trips_the_firmware_failsafe(personality: str) -> None:
    async with rig(personality, px4_keepalive=False) as r:
        link, v = r.link, r.vehicle
        timeout_param = "COM_OF_LOSS_T" if personality == "px4" else "GUID_TIMEOUT"
        v.set_param(timeout_param, 0.5)
        sent = tap_setpoints(link)
        last_cmd_s = [0.0]

        async def protection() -> None:
            while True:
                link.send_acceleration([0.0, 1.0, 0.0])
                last_cmd_s[0] = link.clock()  # on the link's clock, after the call
                await asyncio.sleep(0.05)

        # Keep-alive off: nothing goes out in IDLE. The stream starts with the request (ENTERING);
        # PX4 answers TEMPORARILY_REJECTED until it has seen about a second of it, and the
        # machine's DO_SET_MODE retries get OFFBOARD in then.
        task = asyncio.create_task(protection())
        assert await link.takeover(timeout_s=4.0)
        await asyncio.sleep(0.3)
        task.cancel()  # the protection goes silent: no fresh command, so nothing is sent
        kind = "failsafe" if personality == "px4" else "guided_timeout"
        await wait_until(lambda: any(e.kind == kind for e in v.events), 3.0, kind)
        event = next(e for e in v.events if e.kind == kind)
        last_rx_s = max(rec.time_s for rec in v.log.find("SET_POSITION_TARGET_LOCAL_NED"))
        assert event.time_s - last_rx_s >= 0.5 - 0.05  # not before the firmware's timeout
        # Repeats of the last command for command_hold_s at most (both times on the link's
        # clock, so no scheduling delay enters the comparison).
        assert sent and sent[-1][0] <= last_cmd_s[0] + link.settings.command_hold_s + 1e-6
        if personality == "px4":
            assert v.mode.name == "POSCTL"  # COM_OBL_RC_ACT = 0
            await wait_until(
                lambda: link.takeover_phase is TakeoverPhase.HOLDOFF, 2.0, "the link to yield"
            )
        else:
            assert v.mode.name == "GUIDED"  # ArduCopter brakes and stays in GUIDED


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_frames_and_force_set_are_refused_as_the_firmware_would(personality: str) -> None:
    """We only ever send frame 1 / mask 3135; here is what the firmware does with the others
    (PX4 drops them; ArduCopter drops them and re-initialises guided: the vehicle stops)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    async with rig(personality) as r:
        link, v = r.link, r.vehicle
        assert isinstance(link, PymavlinkLink)
        if personality == "px4":
            await asyncio.sleep(1.1)
        task = asyncio.create_task(command_for(link, [0.0, 0.5, 0.0], 5.0))
        assert await link.takeover(timeout_s=4.0)
        other = mavlink.MAVLink(None, 1, 197)
        for frame, mask in ((12, 3135), (1, 3135 | 512)):
            msg = mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, frame, mask, 0, 0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0
            )
            link.transport.write(msg.pack(other))
        await asyncio.sleep(0.3)
        task.cancel()
        theirs = [
            rec for rec in v.log.find("SET_POSITION_TARGET_LOCAL_NED") if rec.src_component == 197
        ]
        assert [rec.treatment for rec in theirs] == ["refused", "refused"]
        assert "unsupported" in theirs[0].reason.lower() or "frame" in theirs[0].reason.lower()
        assert "force" in theirs[1].reason.lower()
        if personality == "ardupilot":
            assert [e.kind for e in v.events].count("guided_stop") == 2
        ours = [
            rec
            for rec in v.log.find("SET_POSITION_TARGET_LOCAL_NED", treatment="accepted")
            if rec.src_component == 196
        ]
        assert ours and all(rec.fields["coordinate_frame"] == 1 for rec in ours)
        await link.hand_back(timeout_s=3.0)


async def test_message_intervals_are_requested_and_acknowledged_over_a_signed_link(
    tmp_path: Path,
) -> None:
    key_file = tmp_path / "signing.key"
    key_file.write_bytes(bytes(range(100, 132)))
    async with rig(
        "ardupilot", fast_heartbeat=False, position_rate_hz=40.0, signing_key_file=str(key_file)
    ) as r:
        link, v = r.link, r.vehicle
        assert isinstance(link, PymavlinkLink)
        sent: list[bytes] = []
        link.add_tap(lambda direction, _t, data: sent.append(data) if direction == "out" else None)
        await wait_until(
            lambda: (
                link.session.stream_status.get(32) == "accepted"
                and link.session.stream_status.get(30) == "accepted"
            ),
            3.0,
            "COMMAND_ACKs",
        )
        assert v.message_interval_s("onboard", 32) == pytest.approx(1 / 40.0)
        await link.wait_for_pose(3.0)
        n0 = len(link.poses)
        await wait_until(lambda: len(link.poses) > n0 + 10, 3.0, "poses at the new rate")
        await wait_until(lambda: bool(sent), 2.0, "our own heartbeat")
        # Every packet we send carries a MAVLink 2 signature (incompat flag 0x01, 13 bytes).
        assert all(p[0] == 0xFD and p[2] & 0x01 for p in sent)


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_mavsdk_backend_stops_to_hold_when_commands_go_stale(personality: str) -> None:
    """MAVSDK repeats the last setpoint by itself; stale commands end in Hold instead."""
    async with rig(personality, "mavsdk") as r:
        link, v = r.link, r.vehicle
        await link.wait_for_offboard_ready(5.0)  # type: ignore[attr-defined]
        if personality == "px4":
            await asyncio.sleep(1.1)
        task = asyncio.create_task(command_for(link, [1.0, 0.0, 0.0], 8.0))
        assert await link.takeover(timeout_s=4.0)
        await asyncio.sleep(0.3)
        task.cancel()
        await wait_until(lambda: link.takeover_phase is TakeoverPhase.IDLE, 2.0, "the abort")
        holds = {"AUTO.LOITER"} if personality == "px4" else {"LOITER", "BRAKE"}
        await wait_until(lambda: v.mode.name in holds, 3.0, "Hold")
        assert link.health().takeover is TakeoverPhase.IDLE


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_mavsdk_sends_no_setpoint_after_heartbeat_loss_and_the_failsafe_trips(
    personality: str,
) -> None:
    """MAVSDK repeats the last setpoint by itself: after the autopilot's heartbeat stops, none of
    those may reach the wire, so the firmware's offboard/guided timeout applies."""
    async with rig(personality, "mavsdk") as r:
        link, v = r.link, r.vehicle
        await link.wait_for_offboard_ready(5.0)  # type: ignore[attr-defined]
        v.set_param("COM_OF_LOSS_T" if personality == "px4" else "GUID_TIMEOUT", 0.5)
        if personality == "px4":
            await asyncio.sleep(1.1)
        sent = tap_setpoints(link)
        task = asyncio.create_task(command_for(link, [0.0, 1.0, 0.0], 12.0))
        assert await link.takeover(timeout_s=4.0)
        await asyncio.sleep(0.3)
        st = link.state
        assert st is not None
        # The vehicle stops its heartbeat (and keeps listening): fresh commands keep coming.
        link.session.submit_command(
            CommandLong(st.system_id, 1, 511, (0.0, -1.0, 0, 0, 0, 0, 0)), link.clock()
        )
        await wait_until(lambda: not link.healthy(), 4.0, "heartbeat loss")
        lost_s = link.clock()
        kind = "failsafe" if personality == "px4" else "guided_timeout"
        await wait_until(lambda: any(e.kind == kind for e in v.events), 4.0, kind)
        task.cancel()
        assert any(t < lost_s and afy == 1.0 for t, _, afy in sent)  # it was streaming before
        assert [s for s in sent if s[0] > lost_s] == []
        assert link.takeover_phase is TakeoverPhase.IDLE


async def test_mavsdk_stops_its_own_repeats_at_a_heartbeat_outside_offboard(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Why the link refreshes the pre-stream: MAVSDK's offboard plugin drops its 20 Hz repeats
    at the first autopilot heartbeat that does not show OFFBOARD more than 3 s after the stream
    (or ``offboard.start()``) began: its guard against streaming to a vehicle the pilot took out
    of offboard. With the link's refresh turned off, the stream MAVSDK was given stops at such a
    heartbeat and does not come back. (Should a MAVSDK release change this, this test says so,
    and PRESTREAM_REFRESH_S can be looked at again.)"""
    import companion.autopilot.mavsdk_link as mavsdk_link

    monkeypatch.setattr(mavsdk_link, "PRESTREAM_REFRESH_S", 1e9)  # set once, never again
    async with rig("px4", "mavsdk", fast_heartbeat=False) as r:
        heard: list[float] = []
        r.link.session.heartbeat_hooks.append(lambda _m, _a, _t: heard.append(r.vehicle.now_s))
        await wait_until(lambda: setpoints(r.vehicle.log), 5.0, "the pre-stream")
        await asyncio.sleep(6.0)
        times = [rec.time_s for rec in r.vehicle.log.find("SET_POSITION_TARGET_LOCAL_NED")]
        began, last = times[0], times[-1]
        assert 2.9 < last - began < 4.5, (began, last)  # stopped after ~3 s of stream...
        assert min(abs(h - last) for h in heard) < 0.1, (last, heard)  # ...at a heartbeat
        assert r.vehicle.now_s - last > 1.5  # and not resumed


async def test_mavsdk_keeps_the_px4_prestream_alive_across_1_hz_heartbeats() -> None:
    """MAVSDK repeats the zero pre-stream at 20 Hz by itself, but stops at a vehicle heartbeat
    outside OFFBOARD (the test above), and PX4 takes a gap over 0.5 s as a new stream that must
    be a second old before OFFBOARD (a takeover was rejected so, and came 1.2 s late, when the
    link set it once a second). The link sets the zero setpoint again five times a second, so
    no gap reaches the vehicle."""
    async with rig("px4", "mavsdk", fast_heartbeat=False) as r:
        link = r.link
        assert isinstance(link, MavsdkLink)
        await wait_until(lambda: link._offboard is not None, 5.0, "MAVSDK's offboard plugin")
        calls: list[float] = []
        real = link._offboard.set_acceleration_ned

        async def counted(a: Any) -> None:
            calls.append(asyncio.get_running_loop().time())
            await real(a)

        link._offboard.set_acceleration_ned = counted
        await wait_until(lambda: setpoints(r.vehicle.log), 5.0, "the pre-stream")
        since = r.vehicle.now_s
        await asyncio.sleep(3.2)  # three 1 Hz heartbeats
        times = [rec.time_s for rec in r.vehicle.log.find("SET_POSITION_TARGET_LOCAL_NED")]
        times = [t for t in times if t >= since]
        assert len(calls) >= 12, calls  # ~5 a second, not once a second
        gaps = [b - a for a, b in itertools.pairwise(times)]
        assert len(times) > 30 and max(gaps) < 0.5, max(gaps)


async def test_ardupilot_at_1_hz_heartbeat_commands_before_guided_shows() -> None:
    """At the real 1 Hz heartbeat, ArduCopter gets the command as soon as it is in GUIDED, not
    up to a second later when a heartbeat shows GUIDED."""
    async with rig("ardupilot", fast_heartbeat=False) as r:
        link = r.link
        sent = tap_setpoints(link)
        active_s: list[float] = []
        link.on_notify(lambda ev: active_s.append(link.clock()) if "ACTIVE" in ev.text else None)
        heard: list[float] = []
        link.session.heartbeat_hooks.append(lambda _m, _a, t: heard.append(t))
        await wait_until(lambda: len(heard) >= 2, 4.0, "a heartbeat")
        n = len(heard)
        await wait_until(lambda: len(heard) > n, 4.0, "the next heartbeat")
        # Right after a heartbeat the next one is about a second away.
        task = asyncio.create_task(command_for(link, [0.0, 2.0, 0.0], 3.0))
        assert await link.takeover(timeout_s=4.0)
        task.cancel()
        first = next(t for t, _, afy in sent if afy == 2.0)
        assert active_s and first < active_s[0]
        assert r.vehicle.mode.name == "GUIDED"
        accepted = r.vehicle.log.find("SET_POSITION_TARGET_LOCAL_NED", treatment="accepted")
        assert accepted
