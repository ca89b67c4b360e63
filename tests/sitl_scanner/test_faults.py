"""Fault injection: each fault happens at its configured rate, is counted, and the host still
receives every valid telegram the sensor sent."""

from __future__ import annotations

import pytest

from companion.errors import ConfigError
from drivers.lms2xx import requests as rq
from drivers.lms2xx.codec import Nak
from sitl_mock.lms291.faults import FaultConfig, FaultInjector, parse_faults

from .conftest import SimHost  # type: ignore[import-not-found]


def _stream_500k(host: SimHost, seconds: float) -> None:
    host.send(rq.set_baud(500000))
    host.run(0.05)
    host.baud = 500000
    host.send(rq.start_continuous())
    host.run(seconds)


def test_crc_and_drop_faults_counted_and_every_valid_frame_received(make_emulator) -> None:  # type: ignore[no-untyped-def]
    faults = FaultConfig(crc_error_rate=0.1, drop_byte_rate=0.1)
    host = SimHost(make_emulator(faults=faults, seed=3))
    host.run(0.2)
    _stream_500k(host, 3.0)
    emu = host.emu
    c = emu.faults.counters
    sent = emu.stats.telegrams_sent
    assert sent > 100
    assert 0.04 * sent < c.crc_corrupted < 0.2 * sent
    assert 0.04 * sent < c.bytes_dropped < 0.2 * sent
    parsed = len(host.telegrams(host.events))
    assert parsed == emu.stats.valid_telegrams_sent
    assert emu.stats.valid_telegrams_sent < sent  # some were spoiled
    assert host.codec.stats.crc_failures > 0


def test_injected_naks_are_counted_and_requests_ignored(make_emulator) -> None:  # type: ignore[no-untyped-def]
    host = SimHost(make_emulator(faults=FaultConfig(nak_rate=0.5), seed=5))
    host.run(0.2)
    answered = 0
    for _ in range(40):
        host.send(rq.request_status())
        events = host.run(0.35)
        answered += len(host.telegrams(events))
        if any(isinstance(e, Nak) for _, e in events):
            assert not host.telegrams(events)  # a NAK-ed request gets no reply
    naks = host.emu.faults.counters.naks_injected
    assert 8 < naks < 32
    assert answered == 40 - naks
    assert host.codec.stats.naks == naks


def test_faults_off_by_default_and_seeded(make_emulator) -> None:  # type: ignore[no-untyped-def]
    host = SimHost(make_emulator())
    host.run(0.2)
    _stream_500k(host, 1.0)
    assert host.emu.faults.counters.crc_corrupted == 0
    assert len(host.telegrams(host.events)) == host.emu.stats.telegrams_sent
    runs = []
    for _ in range(2):
        h = SimHost(make_emulator(faults=FaultConfig(crc_error_rate=0.3), seed=9))
        h.run(0.2)
        _stream_500k(h, 1.0)
        runs.append(h.emu.faults.counters.crc_corrupted)
    assert runs[0] == runs[1] > 0


def test_disconnect_schedule() -> None:
    import numpy as np

    inj = FaultInjector(FaultConfig(disconnect_after_s=2.0), np.random.default_rng(0))
    assert not inj.disconnect_due(1.9, 0)
    assert inj.disconnect_due(2.0, 0)
    assert not inj.disconnect_due(3.0, 1)  # only once
    inj = FaultInjector(FaultConfig(disconnect_rate_hz=2.0), np.random.default_rng(1))
    due = sum(inj.disconnect_due(t * 0.01, 0) for t in range(10_000))  # 100 s
    assert 140 < due < 260


def test_parse_faults() -> None:
    f = parse_faults("crc=0.02, drop=0.01,nak=0.05,disconnect_after=5,disconnect_rate=0.1")
    assert f == FaultConfig(0.02, 0.01, 0.05, 5.0, 0.1)
    assert parse_faults("") == FaultConfig() and not FaultConfig().any and f.any
    with pytest.raises(ConfigError, match="not key=value"):
        parse_faults("crc")
    with pytest.raises(ConfigError, match="needs a number"):
        parse_faults("crc=lots")
    with pytest.raises(ConfigError, match=r"probability in \[0, 1\]"):
        parse_faults("nak=2")


def test_parse_status_faults() -> None:
    f = parse_faults("status_after=5,status_byte=0x54")
    assert f == FaultConfig(status_after_s=5.0, status_byte=0x54) and f.any
    assert parse_faults("status_after=1.5").status_byte == 0x13  # error, by default
    assert parse_faults("status_byte=84").status_byte == 84
    assert not parse_faults("status_byte=0x54").any  # (a byte, but no time: never flagged)
    with pytest.raises(ConfigError, match=r"needs a byte \(decimal or 0x\.\.\)"):
        parse_faults("status_byte=high")
    with pytest.raises(ConfigError, match="must be a byte"):
        parse_faults("status_byte=0x100")
    with pytest.raises(ConfigError, match="status_after_s must be >= 0"):
        parse_faults("status_after=-1")


def test_scans_from_status_after_carry_the_status_byte(make_emulator) -> None:  # type: ignore[no-untyped-def]
    host = SimHost(make_emulator(faults=FaultConfig(status_after_s=1.0, status_byte=0x54)))
    host.run(0.2)
    _stream_500k(host, 1.6)
    scans = [t for _, t in host.telegrams(host.events) if t.command == 0xB0]
    statuses = [t.status for t in scans]
    assert 0x10 in statuses and 0x54 in statuses
    # flagged from the first scan after 1.0 s on, every one of them
    first = statuses.index(0x54)
    assert set(statuses[first:]) == {0x54} and set(statuses[:first]) == {0x10}
    assert host.emu.faults.counters.scans_flagged == len(statuses) - first
