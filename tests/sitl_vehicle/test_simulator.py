"""The one-process simulator: truth, scans from the vehicle's pose, encoder frames, endpoints."""

from __future__ import annotations

import contextlib
import json
import math
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.encoder.frame import EncoderDecoder, EncoderFrameFormat
from drivers.lms2xx.codec import Lms2xxCodec, Telegram
from drivers.lms2xx.replies import MeasuredValues, decode_reply
from drivers.lms2xx.requests import request_scan, request_status
from sitl_mock.scenario import load_scenario, parse_scenario
from sitl_mock.simulator import Simulation

ROOT = Path(__file__).resolve().parents[2]


def test_head_on_without_avoidance_collides_and_truth_says_so():
    sim = Simulation(load_scenario("head_on"), noise=False)
    sim.run_until(sim.scenario.duration_s)
    doc = sim.summary()
    assert doc["collision"] is True and doc["collided_with"] == ["ball"]
    # closing at 10 m/s from 60 m, radii 0.6 + 0.5: the surfaces touch at 5.89 s
    assert abs(doc["first_collision_s"] - 5.89) < 0.02
    assert doc["min_separation_m"] < 0.0
    assert doc["mode_history"] == [{"t": 0.0, "mode": "AUTO.MISSION"}]
    path = doc["vehicle_path"]
    assert len(path) > 250 and path[0]["position_ned_m"] == [0.0, 0.0, -10.0]
    at_4s = next(p for p in path if abs(p["t"] - 4.0) < 1e-6)
    np.testing.assert_allclose(at_4s["position_ned_m"], [20.0, 0.0, -10.0], atol=0.05)
    ball = doc["obstacle_paths"]["ball"]
    at_4s = next(p for p in ball if abs(p["t"] - 4.0) < 1e-6)
    np.testing.assert_allclose(at_4s["center_ned_m"], [40.0, 0.0, -10.0], atol=1e-6)
    json.dumps(doc, allow_nan=False)  # the document is strict JSON


def test_the_outcome_is_judged_up_to_judge_until_and_the_paths_go_on():
    # head-on unprotected collides at 5.89 s: judged up to 5 s it has not yet; the vehicle's
    # path is still sampled to the end (a real-time flight's grace after the daemon stopped)
    sim = Simulation(load_scenario("head_on"), noise=False, judge_until_s=5.0)
    sim.run_until(8.0)
    doc = sim.summary()
    assert doc["collision"] is False and doc["first_collision_s"] is None
    assert 0.0 < doc["min_separation_m"] < 10.0  # the separation at 5 s, still closing
    assert abs(doc["judged_end_time_s"] - 5.0) < 0.02 and abs(doc["end_time_s"] - 8.0) < 0.02
    assert abs(doc["vehicle_path"][-1]["t"] - 8.0) < 0.06


def test_a_miss_is_no_collision_and_reports_the_separation():
    data = {
        "name": "miss",
        "duration_s": 10.0,
        "vehicle": {"cruise_velocity_ned_m_s": [5.0, 0.0, 0.0]},
        "obstacle": [
            {
                "name": "ball",
                "shape": "sphere",
                "radius_m": 0.6,
                "start_ned_m": [60.0, 5.0, -10.0],
                "velocity_ned_m_s": [-5.0, 0.0, 0.0],
            }
        ],
    }
    sim = Simulation(parse_scenario(data), autopilot="ardupilot", noise=False)
    sim.run_until(10.0)
    doc = sim.summary()
    assert doc["collision"] is False and doc["first_collision_s"] is None
    assert abs(doc["min_separation_m"] - (5.0 - 1.1)) < 0.02
    assert abs(doc["min_separation_time_s"] - 6.0) < 0.02
    assert doc["autopilot"] == "ardupilot" and doc["final_mode"] == "AUTO"


def _read_scan(sim: Simulation, codec: Lms2xxCodec, timeout_s: float = 2.0) -> MeasuredValues:
    end = sim.now_s + timeout_s
    while sim.now_s < end:
        sim.step(0.005)
        for ev in codec.feed(sim.scanner_read()):
            if isinstance(ev, Telegram):
                reply = decode_reply(ev)
                if isinstance(reply, MeasuredValues):
                    return reply
    raise AssertionError("no scan telegram")


def test_scanner_sees_the_world_from_the_vehicles_own_pose():
    sim = Simulation(load_scenario("head_on"), noise=False)
    sim.run_until(1.0)
    # the vehicle leaves its cruise line (brakes and holds): a scanner that followed the
    # scenario's straight line, not the vehicle, would now be metres off
    sim.vehicle.set_mode("AUTO.LOITER")
    sim.run_until(3.0)
    x_vehicle = float(sim.vehicle.state.position_ned_m[0])
    assert x_vehicle < 15.0 - 2.0
    codec = Lms2xxCodec("host")
    sim.scanner_write(request_scan())
    reply = _read_scan(sim, codec)
    emitted = sim.emulators["front"].last_scan
    assert emitted is not None
    middle = 180  # 90 degrees: straight ahead at 0.5-degree resolution
    t_beam = float(emitted.beam_times_s[middle])
    # ray/sphere by hand from the vehicle's pose at the beam's instant, through the mount
    scanner = sim.scenario.scanner(None).mount.pose_fn(sim.vehicle.pose_at)(t_beam)
    origin = scanner.origin_ned_m
    direction = scanner.rotation_ned_from_scanner @ np.array([1.0, 0.0, 0.0])
    to_center = np.array([60.0 - 5.0 * t_beam, 0.0, -10.0]) - origin
    along = float(direction @ to_center)
    miss2 = float(to_center @ to_center) - along * along
    expected = along - math.sqrt(0.6**2 - miss2)
    cruise_expected = (60.0 - 5.0 * t_beam) - 0.6 - (5.0 * t_beam + 0.2)
    assert abs(expected - cruise_expected) > 5.0  # the vehicle is far from its cruise line
    assert abs(float(emitted.true_ranges_m[middle]) - expected) < 0.05
    ranges_m, _ = reply.ranges_m()
    assert abs(float(ranges_m[middle]) - expected) < 0.06  # what the wire says (cm, with bias)


def test_encoder_frames_carry_the_tilt_the_scanner_uses():
    channel = f"h6-{random.random()}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    try:
        sim = Simulation(load_scenario("from_above"), can_bus=tx, encoder_rate_hz=100.0)
        sim.run_until(1.0)
        decoder = EncoderDecoder(EncoderFrameFormat())
        samples = []
        while (msg := rx.recv(0.0)) is not None:
            sample = decoder.decode(msg, msg.timestamp)
            if sample is not None:
                # the virtual bus re-stamps frames with the wall clock; frame k is due at k/100 s
                samples.append((len(samples) / 100.0, sample.tilt_rad))
        assert len(samples) == 101  # 0 .. 1 s at 100 Hz
        emulator_tilt = sim.emulators["front"].tilt_at
        assert emulator_tilt is not None
        for t, tilt in samples[::10]:
            assert abs(tilt - float(emulator_tilt(t))) < math.radians(0.1)
        assert max(s[1] for s in samples) - min(s[1] for s in samples) > math.radians(20)
    finally:
        tx.shutdown()
        rx.shutdown()


def _ready_lines(proc):
    """The simulator's JSON lines up to and with its {"ready": true}."""
    lines = []
    while not lines or "ready" not in lines[-1]:
        line = proc.stdout.readline()
        assert line, proc.stderr.read() if proc.stderr else "simulator exited"
        lines.append(json.loads(line))
    return lines


def _recv_until(sock, mav, pred, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            data = sock.recv(65536)
        except TimeoutError:
            continue
        for msg in mav.parse_buffer(data) or []:
            if pred(msg):
                return msg
    raise AssertionError("expected message not received")


def test_simulator_process_serves_mavlink_scanner_can_and_writes_truth_on_sigterm(tmp_path):
    truth = tmp_path / "truth.json"
    group = f"239.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}"
    port = random.randint(20000, 60000)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_mock.simulator",
            "--scenario",
            "from_above",
            "--mavlink",
            "udpin:127.0.0.1:0",
            "--scanner-tcp",
            "127.0.0.1:0",
            "--can-channel",
            group,
            "--can-port",
            str(port),
            "--truth-out",
            str(truth),
            "--duration",
            "60",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        lines = _ready_lines(proc)
        by_kind = {(d.get("endpoint"), d.get("kind")): d for d in lines}
        mav_ep = by_kind[("mavlink", None)]
        scanner_ep = by_kind[("scanner", "tcp")]
        can_ep = by_kind[("can", None)]
        assert can_ep["channel"] == group
        # MAVLink: the vehicle flies the mission, armed (as after takeoff)
        host, mport = mav_ep["local"].rsplit(":", 1)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(0.5)
        sock.bind(("127.0.0.1", 0))
        mav = mavlink.MAVLink(None, 245, 191)
        sock.sendto(mav.heartbeat_encode(18, 8, 0, 0, 0, 3).pack(mav), (host, int(mport)))
        hb = _recv_until(sock, mav, lambda m: m.get_type() == "HEARTBEAT")
        assert hb.custom_mode == (4 << 16) | (4 << 24) and hb.base_mode & 128
        pos = _recv_until(sock, mav, lambda m: m.get_type() == "LOCAL_POSITION_NED")
        assert pos.vx > 4.5
        sock.close()
        # the scanner answers on TCP
        shost, sport = scanner_ep["address"].rsplit(":", 1)
        codec = Lms2xxCodec("host")
        with socket.create_connection((shost, int(sport)), timeout=5) as tcp:
            tcp.sendall(request_status())
            deadline = time.monotonic() + 5
            got = False
            while not got and time.monotonic() < deadline:
                got = any(isinstance(e, Telegram) for e in codec.feed(tcp.recv(4096)))
            assert got
        # the encoder frames are on the multicast bus
        bus = can.Bus(interface="udp_multicast", channel=group, port=port)
        try:
            msg = bus.recv(5.0)
            assert msg is not None and msg.arbitration_id == EncoderFrameFormat().arbitration_id
        finally:
            bus.shutdown()
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=15)
    assert proc.returncode == 0, err
    final = json.loads(out.strip().splitlines()[-1])
    assert final["truth"] == str(truth) and final["collision"] is False
    doc = json.loads(truth.read_text())
    assert doc["scenario"] == "from-above" and doc["encoder_frames_sent"] > 0
    assert doc["mode_history"][0]["mode"] == "AUTO.MISSION"
    assert 0.5 < doc["end_time_s"] < 30
    for key in ("collision", "min_separation_m", "vehicle_path", "obstacle_paths", "events"):
        assert key in doc


def test_a_held_simulator_keeps_its_world_still_until_sigusr1(tmp_path):
    """--hold (selfprotect sim starts its daemon first): endpoints open, the scanner accepts a
    host, but no MAVLink leaves and no scenario time passes until SIGUSR1; then the clock starts
    at 0 and says when (t0_monotonic), and the held seconds are not in the truth."""
    truth = tmp_path / "truth.json"
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl_mock.simulator", "--scenario", "head_on", "--hold",
         "--mavlink", f"udpout:127.0.0.1:{gcs.getsockname()[1]}", "--scanner-tcp", "127.0.0.1:0",
         "--truth-out", str(truth), "--duration", "30"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        lines = _ready_lines(proc)
        assert lines[-1]["held"] is True
        held_from = time.monotonic()
        scanner = next(d for d in lines if d.get("endpoint") == "scanner")["address"]
        host, port = scanner.rsplit(":", 1)
        with socket.create_connection((host, int(port)), timeout=5):
            pass  # a host can connect to a held scanner
        quiet = []
        while time.monotonic() - held_from < 1.0:
            with contextlib.suppress(TimeoutError):
                quiet.append(gcs.recv(65536))
        assert quiet == []  # a running vehicle streams at 50 Hz and beats its heart at 1 Hz
        before = time.monotonic()
        proc.send_signal(signal.SIGUSR1)
        started = json.loads(proc.stdout.readline())
        after = time.monotonic()
        assert started["started"] is True
        assert before - 0.05 <= started["t0_monotonic"] <= after
        mav = mavlink.MAVLink(None, 245, 191)
        hb = _recv_until(gcs, mav, lambda m: m.get_type() == "HEARTBEAT", timeout_s=5.0)
        assert hb.base_mode & 128  # armed, flying its mission
        time.sleep(0.5)
        flown = time.monotonic() - started["t0_monotonic"]
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=15)
        gcs.close()
    assert proc.returncode == 0, err
    end_s = json.loads(truth.read_text())["end_time_s"]
    assert after - held_from >= 1.0 and 0.4 <= end_s <= flown + 0.1, (end_s, flown)


def test_a_held_simulator_never_released_gives_up(tmp_path):
    """A parent that died before releasing the world must not leave the ports held forever."""
    proc = subprocess.run(
        [sys.executable, "-m", "sitl_mock.simulator", "--scenario", "head_on", "--hold",
         "--hold-timeout", "0.5", "--mavlink", "udpout:127.0.0.1:9", "--scanner-tcp",
         "127.0.0.1:0"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 1
    assert "never released" in proc.stderr
    assert '"held": true' in proc.stdout and '"started"' not in proc.stdout


def test_in_memory_pipes_let_a_companion_dodge_in_simulated_time():
    """A scripted companion on the in-memory MAVLink pipe: offboard, sidestep, no collision."""
    sim = Simulation(load_scenario("head_on"), noise=False)
    mav = mavlink.MAVLink(None, 245, 191)
    heard = []

    def pump():
        heard.extend(mav.parse_buffer(sim.mavlink_read("onboard")) or [])

    def accel(a_east):
        msg = mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 3135, 0, 0, 0, 0, 0, 0, 0.0, a_east, 0.0, 0, 0
        )
        sim.mavlink_write("onboard", msg.pack(mav))

    sim.mavlink_write("onboard", mav.heartbeat_encode(18, 8, 0, 0, 0, 3).pack(mav))
    while sim.now_s < 3.0:  # stream for a while first, as PX4 requires
        if round(sim.now_s * 100) % 5 == 0:
            accel(0.0)
        sim.step(0.01)
        pump()
    sim.mavlink_write(
        "onboard", mav.command_long_encode(1, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0).pack(mav)
    )
    pump()
    assert any(m.get_type() == "COMMAND_ACK" and m.result == 0 for m in heard)
    while sim.now_s < 5.0:  # 2 m/s^2 east for 2 s: about 3.7 m aside
        if round(sim.now_s * 100) % 5 == 0:
            accel(2.0)
        sim.step(0.01)
        pump()
    sim.run_until(8.0)  # stream stops: COM_OF_LOSS_T failsafe -> Position hold
    doc = sim.summary()
    assert doc["collision"] is False and doc["min_separation_m"] > 1.5
    modes = [m["mode"] for m in doc["mode_history"]]
    assert modes == ["AUTO.MISSION", "OFFBOARD", "POSCTL"]
    assert doc["setpoints"]["accepted"] > 30
    assert any(e["kind"] == "failsafe" for e in doc["events"])
    assert any(m.get_type() == "LOCAL_POSITION_NED" for m in heard)
