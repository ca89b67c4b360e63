"""`selfprotect mock-vehicle` as a subprocess, and the udpout link answering any peer."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.autopilot import MockVehicle, VehicleConfig
from sitl_mock.autopilot.personality import ARDUPILOT
from sitl_mock.autopilot.record import read_jsonl
from sitl_mock.autopilot.server import VehicleServer
from sitl_mock.autopilot.udp import parse_endpoint

ROOT = Path(__file__).resolve().parents[2]


def _recv_until(sock: socket.socket, mav, pred, timeout_s: float = 10.0):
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


def test_mock_vehicle_subprocess_udpin_with_record(tmp_path):
    record = tmp_path / "rx.jsonl"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "companion.cli.main",
            "mock-vehicle",
            "--autopilot",
            "ardupilot",
            "--system-id",
            "7",
            "--onboard",
            "udpin:127.0.0.1:0",
            "--gcs",
            "none",
            "--record",
            str(record),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        endpoint = json.loads(proc.stdout.readline())
        ready = json.loads(proc.stdout.readline())
        assert ready["ready"] is True and endpoint["system_id"] == 7
        host, port = endpoint["local"].rsplit(":", 1)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(0.5)
        sock.bind(("127.0.0.1", 0))
        mav = mavlink.MAVLink(None, 245, 191)
        sock.sendto(mav.heartbeat_encode(18, 8, 0, 0, 0, 3).pack(mav), (host, int(port)))
        hb = _recv_until(sock, mav, lambda m: m.get_type() == "HEARTBEAT")
        assert hb.get_srcSystem() == 7 and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        sock.sendto(
            mav.command_long_encode(7, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0).pack(mav), (host, int(port))
        )
        ack = _recv_until(sock, mav, lambda m: m.get_type() == "COMMAND_ACK")
        assert (ack.command, ack.result) == (176, 0)
        hb = _recv_until(sock, mav, lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 4)
        sock.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert proc.returncode == 0
    rows = read_jsonl(record)
    set_mode = [r for r in rows if r["name"] == "COMMAND_LONG"]
    assert set_mode and set_mode[0]["treatment"] == "accepted"
    assert set_mode[0]["fields"]["command"] == 176 and set_mode[0]["src_system"] == 245


async def test_udpout_link_sends_to_target_and_answers_other_ports():
    target = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target.bind(("127.0.0.1", 0))
    target.setblocking(False)
    port = target.getsockname()[1]
    vehicle = MockVehicle(VehicleConfig(ARDUPILOT))
    server = VehicleServer(vehicle, {"onboard": parse_endpoint(f"udpout:127.0.0.1:{port}")})
    await server.open()
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.setblocking(False)
    loop = asyncio.get_running_loop()
    try:
        vehicle.step(0.01)
        server.flush()
        mav = mavlink.MAVLink(None, 245, 191)
        data = await asyncio.wait_for(loop.sock_recv(target, 65536), 5)
        assert any(m.get_type() == "HEARTBEAT" for m in mav.parse_buffer(data) or [])
        # a peer on another port speaks: it is answered too
        await loop.sock_sendto(
            other, mav.ping_encode(1, 2, 0, 0).pack(mav), server.links["onboard"].local_address
        )
        msgs = []
        while not any(m.get_type() == "PING" for m in msgs):
            data = await asyncio.wait_for(loop.sock_recv(other, 65536), 5)
            msgs += mav.parse_buffer(data) or []
    finally:
        server.close()
        target.close()
        other.close()


def test_parse_endpoint_errors_name_the_problem():
    import pytest

    from companion.errors import ConfigError

    assert parse_endpoint("udpout://10.0.0.2:14540").port == 14540
    for bad in ("tcp:1.2.3.4:5", "udpout:127.0.0.1:0", "udpin:host:abc", "udpout"):
        with pytest.raises(ConfigError, match="endpoint"):
            parse_endpoint(bad)


async def test_tcpin_link_is_a_byte_stream_both_ways():
    """ArduPilot SITL style: the vehicle listens on TCP; a client gets its telemetry and may
    send a message cut at any byte (a stream, as a serial port): it is still understood."""
    vehicle = MockVehicle(VehicleConfig(ARDUPILOT))
    spec = parse_endpoint("tcpin:127.0.0.1:0")
    assert spec.mode == "tcpin"
    server = VehicleServer(vehicle, {"onboard": spec})
    await server.open()
    host, port = server.links["onboard"].local_address
    reader, writer = await asyncio.open_connection(host, port)
    mav = mavlink.MAVLink(None, 245, 191)
    try:
        vehicle.step(0.01)
        server.flush()
        msgs: list = []
        while not any(m.get_type() == "HEARTBEAT" for m in msgs):
            msgs += mav.parse_buffer(await asyncio.wait_for(reader.read(4096), 5)) or []
        ping = mav.ping_encode(1, 2, 0, 0).pack(mav)
        for piece in (ping[:3], ping[3:11], ping[11:]):  # one message, three reads
            writer.write(piece)
            await writer.drain()
            await asyncio.sleep(0.02)
        msgs = []
        while not any(m.get_type() == "PING" for m in msgs):
            msgs += mav.parse_buffer(await asyncio.wait_for(reader.read(4096), 5)) or []
    finally:
        writer.close()
        server.close()
