"""A sans-I/O SICK LMS291-S05: bytes from the host in, paced bytes to the host out.

``receive(data, now_s, host_baud)`` takes what the host sent (garbled if the host's UART runs at
another rate than the sensor's), ``poll(now_s)`` returns what the sensor has put on the wire by
then, paced at 10 bits a byte at its current rate, and ``next_event_s()`` says when it next has
something to send. No clock, no I/O: the edges (:mod:`sitl_mock.lms291.servers`) or the
simulator pass the time (scenario seconds, the same time base as ``pose_at``/``tilt_at``).

Behaviour (PROTOCOL.md): the 90h power-on string at 9600 baud after a boot delay; ACK (06h) then
the reply to every request, NAK (15h) for a bad CRC, silence for another unit's address, 92h for
an illogical command; 20h modes (installation with password, continuous 24h, on request 25h, baud
40h/41h/42h/48h whose A0h reply goes out at the old rate, the new rate applying after it); 30h
01h one scan; 31h status; 3Ah type; 3Bh variant (180 deg / 0.25 deg rejected); 74h/77h
configuration (unit block E, real-time indices block C bit 1, measuring mode block D; 77h only in
installation mode); 10h reset (ACK, 91h, 90h at 9600). Streaming sends a B0h telegram whenever
the line is free and a new scan is complete (scans every ``turns x 13.32 ms``): too slow a rate
skips scans, as the real sensor does. A request while streaming cuts the telegram in flight short.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.errors import ConfigError
from drivers.lms2xx.codec import Discarded, Lms2xxCodec, Telegram
from drivers.lms2xx.constants import (
    ACK,
    DEFAULT_PASSWORD,
    MEASURING_MODES,
    MODE_CHANGE_BAD_PASSWORD,
    MODE_CHANGE_OK,
    MODE_CONTINUOUS_ALL,
    MODE_INSTALLATION,
    MODE_ON_REQUEST,
    NAK,
    POWER_UP_BAUD,
    REQUEST_MEASURED_FULL_SCAN,
    STATUS_OK,
    UNIT_CODES,
    UNIT_TO_CODE,
    baud_to_code,
)
from drivers.lms2xx.lms_config import LmsConfig
from drivers.lms2xx.replies import (
    encode_config_reply,
    encode_config_write_reply,
    encode_invalid_command,
    encode_measured_values,
    encode_mode_change_reply,
    encode_power_on,
    encode_reset_ack,
    encode_status_reply,
    encode_type_reply,
    encode_variant_reply,
)
from drivers.lms2xx.requests import (
    InvalidRequest,
    MeasuredValuesRequest,
    OperatingModeRequest,
    ReadConfigRequest,
    Request,
    ResetRequest,
    StatusRequest,
    TypeRequest,
    VariantRequest,
    WriteConfigRequest,
    parse_request,
)
from drivers.lms2xx.status_block import StatusReply
from sitl_mock.lms291.faults import FaultConfig, FaultCounters, FaultInjector
from sitl_mock.lms291.line import SerialLine, Transmission, garble
from sitl_mock.lms291.optics import Variant, cast_scan
from sitl_mock.lms291.sensor_model import SensorModel
from sitl_mock.world import PoseFn, TiltFn, World

INTER_BYTE_TIMEOUT_S = 0.006
"""Host -> sensor: more than 6 ms between bytes and the sensor drops the partial telegram."""
MOTOR_RPM = 4500  # 75 Hz mirror


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """The emulated unit and its timing. Defaults: an LMS291-S05 as it leaves the factory.

    Delays are short by default so tests run fast; the manual's worst cases are 60 ms for ACK
    and replies, 3 s for a mode change, 7 s for a unit change, 60 s for power-on.
    """

    unit_address: int = 0x00  # replies carry 0x80 | unit_address
    angle_deg: int = 180
    resolution_cdeg: int = 50
    unit: str = "cm"
    measuring_mode: int = 0x00
    real_time_indices: bool = False
    password: bytes = DEFAULT_PASSWORD
    type_string: str = "LMS291;S05 V02.10"
    power_on_text: str = "LMS291;S05 power on"
    boot_delay_s: float = 0.02
    ack_delay_s: float = 0.001
    reply_delay_s: float = 0.003
    mode_change_delay_s: float = 0.005
    config_write_delay_s: float = 0.02
    processing_delay_s: float = 0.0  # from a scan's last beam to the start of its telegram


@dataclass(slots=True)
class EmulatorStats:
    """Counters a test can check against what the host saw."""

    telegrams_sent: int = 0  # telegrams whose last byte went out (damaged or not)
    valid_telegrams_sent: int = 0  # ... of which no fault spoiled (the host must see each)
    telegrams_aborted: int = 0  # streamed telegrams cut short by a request
    scans_sent: int = 0  # streamed B0h telegrams fully sent (30h replies are not counted)
    scans_skipped: int = 0  # scans completed while streaming that the line had no time for
    requests: int = 0  # good request telegrams (CRC ok, our address)
    requests_by_command: dict[int, int] = field(default_factory=dict)
    acks_sent: int = 0
    naks_sent: int = 0  # for bad CRCs (injected NAKs are in faults.naks_injected)
    invalid_requests: int = 0  # answered with 92h
    wrong_address: int = 0  # ignored: another unit's address
    ignored_while_booting: int = 0  # bytes
    garbled_bytes_in: int = 0  # host bytes received at the wrong baud (arrive as junk)
    rx_timeouts: int = 0  # partial requests dropped after a > 6 ms gap
    faults: FaultCounters = field(default_factory=FaultCounters)


@dataclass(frozen=True, slots=True, eq=False)
class EmittedScan:
    """The truth behind the last B0h telegram built: for tests and recordings."""

    scan_index: int
    start_s: float
    beam_times_s: NDArray[np.float64]
    true_ranges_m: NDArray[np.float64]
    words: NDArray[np.uint16]
    unit: str


class Lms291Emulator:
    """One emulated LMS291 (see the module docstring). All times are scenario seconds."""

    def __init__(
        self,
        world: World,
        pose_at: PoseFn,
        tilt_at: TiltFn | None = None,
        *,
        config: EmulatorConfig | None = None,
        faults: FaultConfig | None = None,
        sensor: SensorModel | None = None,
        seed: int = 0,
        start_s: float = 0.0,
    ) -> None:
        self.world = world
        self.pose_at = pose_at
        self.tilt_at = tilt_at
        self.config = config or EmulatorConfig()
        if self.config.unit not in UNIT_TO_CODE:
            raise ConfigError(f"mock LMS291 unit must be 'cm' or 'mm', got {self.config.unit!r}")
        # Independent streams, so enabling a fault does not change the noise of the scans.
        noise_rng, fault_rng, self._junk_rng = np.random.default_rng(seed).spawn(3)
        self.sensor = sensor or SensorModel(noise_rng, max_range_m=world.max_range_m)
        self.faults = FaultInjector(faults or FaultConfig(), fault_rng)
        self.stats = EmulatorStats(faults=self.faults.counters)
        self.last_scan: EmittedScan | None = None
        self._line = SerialLine(POWER_UP_BAUD)
        self._codec = Lms2xxCodec("sensor")
        self._stream_memo: tuple[tuple[object, ...], tuple[int, float]] | None = None
        self._last_rx_s: float | None = None
        self._lms_config = LmsConfig(
            measuring_mode=self.config.measuring_mode,
            unit_code=UNIT_TO_CODE[self.config.unit],
        ).with_real_time_indices(self.config.real_time_indices)
        self._power_on(start_s)

    # -- public API ---------------------------------------------------------------------------
    @property
    def baud(self) -> int:
        """The rate the sensor's UART runs at now."""
        return self._line.baud

    @property
    def operating_mode(self) -> int:
        return self._mode

    @property
    def streaming(self) -> bool:
        return self._stream_since_s is not None

    @property
    def variant(self) -> Variant:
        return self._variant

    @property
    def lms_config(self) -> LmsConfig:
        return self._lms_config

    @property
    def booted(self) -> bool:
        return self._booted

    def receive(self, data: bytes, now_s: float, host_baud: int | None = None) -> None:
        """Bytes from the host at ``now_s``; ``host_baud`` None means "same rate" (TCP)."""
        self._advance(now_s)
        if not data:
            return
        if not self._booted:
            self.stats.ignored_while_booting += len(data)
            return
        if host_baud is not None and host_baud != self.baud:
            self.stats.garbled_bytes_in += len(data)
            data = garble(data, self._junk_rng, self.baud, host_baud)
        if (
            self._last_rx_s is not None
            and now_s - self._last_rx_s > INTER_BYTE_TIMEOUT_S
            and self._codec.buffered
        ):
            self.stats.rx_timeouts += 1
            self._codec.reset()
        self._last_rx_s = now_s
        for event in self._codec.feed(data):
            if isinstance(event, Telegram):
                self._on_telegram(event, now_s)
            elif isinstance(event, Discarded) and event.reason == "crc":
                self._send_byte(NAK, now_s, "nak")
                self.stats.naks_sent += 1

    def poll(self, now_s: float, host_baud: int | None = None) -> bytes:
        """Every byte the sensor has sent by ``now_s`` and not handed out yet.

        With ``host_baud`` set and different from the rate a chunk was sent at, the host's UART
        sees junk instead (the pty edge passes the rate the host set on its port).
        """
        self._advance(now_s)
        chunks = self._line.take()
        if host_baud is None:
            return b"".join(c for c, _ in chunks)
        return b"".join(
            c if baud == host_baud else garble(c, self._junk_rng, host_baud, baud)
            for c, baud in chunks
        )

    def next_event_s(self) -> float | None:
        """When the sensor next puts a byte on the wire; None = nothing until the host speaks."""
        if self._line.pending_output:
            return -math.inf
        t = self._line.next_event_s()
        if t is None and self._stream_since_s is not None:
            t = self._next_stream_start(self._line.free_s)[1]
        return t

    # -- state --------------------------------------------------------------------------------
    def _power_on(self, now_s: float) -> None:
        """Factory state, then the 90h string at 9600 baud once the boot delay is over."""
        c = self.config
        self._line.baud = POWER_UP_BAUD
        self._mode = MODE_ON_REQUEST
        self._variant = Variant(c.angle_deg, c.resolution_cdeg)
        self._mirror_t0_s = now_s
        self._stream_since_s: float | None = None
        self._last_streamed_k: int | None = None
        self._telegram_counter = 0
        self._booted = False
        self._codec.reset()

        def booted(_: float) -> None:
            self._booted = True

        self._send_telegram(
            encode_power_on(c.power_on_text, address=self._reply_address),
            now_s + c.boot_delay_s,
            on_done=booted,
        )

    @property
    def _reply_address(self) -> int:
        return 0x80 | self.config.unit_address

    # -- requests -----------------------------------------------------------------------------
    def _on_telegram(self, t: Telegram, now_s: float) -> None:
        if t.address not in (0x00, self.config.unit_address):
            self.stats.wrong_address += 1
            return
        self.stats.requests += 1
        by = self.stats.requests_by_command
        by[t.command] = by.get(t.command, 0) + 1
        if self.faults.inject_nak():
            self._send_byte(NAK, now_s, "nak")
            return
        aborted = self._line.abort_in_flight(("scan",))
        if aborted is not None:
            self.stats.telegrams_aborted += 1
        self._send_byte(ACK, now_s + self.config.ack_delay_s, "ack")
        self.stats.acks_sent += 1
        self._dispatch(parse_request(t), now_s)

    def _dispatch(self, req: Request, now_s: float) -> None:
        c = self.config
        ready = now_s + c.reply_delay_s
        addr = self._reply_address
        match req:
            case StatusRequest():
                self._send_telegram(encode_status_reply(self._status(), address=addr), ready)
            case TypeRequest():
                self._send_telegram(encode_type_reply(c.type_string, address=addr), ready)
            case OperatingModeRequest():
                self._operating_mode(req, now_s + c.mode_change_delay_s)
            case MeasuredValuesRequest(mode=mode) if mode == REQUEST_MEASURED_FULL_SCAN:
                k = self._latest_complete_k(now_s)
                if k is None:
                    k = 0
                send_at = max(ready, self._completion_s(k) + c.processing_delay_s)
                self._send_telegram(self._scan_telegram(k), send_at, kind="scan_reply")
            case VariantRequest():
                self._set_variant(req, now_s, ready)
            case ReadConfigRequest():
                self._send_telegram(encode_config_reply(self._lms_config, address=addr), ready)
            case WriteConfigRequest(config=cfg):
                # Only in installation mode, and only values the sensor has (a unit of cm/mm, a
                # listed measuring mode): anything else is refused, never taken on.
                ok = (
                    self._mode == MODE_INSTALLATION
                    and cfg.unit_code in UNIT_CODES
                    and cfg.measuring_mode in MEASURING_MODES
                )
                if ok:
                    self._lms_config = cfg
                self._send_telegram(
                    encode_config_write_reply(ok, self._lms_config, address=addr),
                    now_s + c.config_write_delay_s,
                )
            case ResetRequest():
                self._send_telegram(
                    encode_reset_ack(address=addr), ready, on_done=lambda end: self._power_on(end)
                )
            case MeasuredValuesRequest() | InvalidRequest():
                self._invalid(ready)

    def _invalid(self, ready: float) -> None:
        self.stats.invalid_requests += 1
        self._send_telegram(encode_invalid_command(address=self._reply_address), ready)

    def _operating_mode(self, req: OperatingModeRequest, ready: float) -> None:
        addr = self._reply_address
        if req.mode == MODE_INSTALLATION:
            ok = req.password == self.config.password
            if ok:
                self._mode = MODE_INSTALLATION
                self._stream_since_s = None
            result = MODE_CHANGE_OK if ok else MODE_CHANGE_BAD_PASSWORD
            self._send_telegram(encode_mode_change_reply(result, address=addr), ready)
            return
        if req.baud is not None:
            new = req.baud

            def switch(_: float) -> None:
                self._line.baud = new

            self._send_telegram(encode_mode_change_reply(address=addr), ready, on_done=switch)
            return
        if req.mode == MODE_ON_REQUEST:
            self._mode = MODE_ON_REQUEST
            self._stream_since_s = None
            self._send_telegram(encode_mode_change_reply(address=addr), ready)
            return
        if req.mode == MODE_CONTINUOUS_ALL:
            self._mode = MODE_CONTINUOUS_ALL

            def start(end: float) -> None:
                if self._mode == MODE_CONTINUOUS_ALL:
                    self._stream_since_s = end
                    self._last_streamed_k = None

            self._send_telegram(encode_mode_change_reply(address=addr), ready, on_done=start)
            return
        self._invalid(ready)  # a mode this emulator does not offer (mean values, fields, ...)

    def _set_variant(self, req: VariantRequest, now_s: float, ready: float) -> None:
        a, r = req.angle_deg, req.resolution_cdeg
        ok = a in (100, 180) and r in (100, 50, 25) and not (a == 180 and r == 25)
        if ok:
            self._variant = Variant(a, r)
            self._mirror_t0_s = now_s  # scans of the new variant start now
            self._last_streamed_k = None
        v = self._variant
        self._send_telegram(
            encode_variant_reply(ok, v.angle_deg, v.resolution_cdeg, address=self._reply_address),
            ready,
        )

    def _status(self) -> StatusReply:
        return StatusReply(
            operating_mode=self._mode,
            measuring_mode=self._lms_config.measuring_mode,
            angle_deg=self._variant.angle_deg,
            resolution_cdeg=self._variant.resolution_cdeg,
            baud_code=baud_to_code(self.baud),
            sensor_address=self.config.unit_address,
            unit_code=self._lms_config.unit_code,
            motor_revolutions=MOTOR_RPM,
            status=STATUS_OK,
        )

    # -- scans --------------------------------------------------------------------------------
    def _scan_start_s(self, k: int) -> float:
        return self._mirror_t0_s + k * self._variant.scan_period_s

    def _completion_s(self, k: int) -> float:
        return self._scan_start_s(k) + self._variant.completion_offset_s

    def _latest_complete_k(self, t: float) -> int | None:
        v = self._variant
        k = math.floor((t - self._mirror_t0_s - v.completion_offset_s) / v.scan_period_s + 1e-9)
        return k if k >= 0 else None

    def _next_stream_start(self, line_free_s: float) -> tuple[int, float]:
        """(scan index, send time) of the next streamed scan once the line is free.

        Asked at every poll while the line is idle, with inputs that change only when a scan
        is sent or the stream or variant changes: the last answer is kept with its inputs.
        """
        assert self._stream_since_s is not None
        key = (
            line_free_s,
            self._stream_since_s,
            self._last_streamed_k,
            self._variant,
            self._mirror_t0_s,
            self.config.processing_delay_s,
        )
        memo = self._stream_memo
        if memo is not None and memo[0] == key:
            return memo[1]
        answer = self._compute_next_stream_start(line_free_s)
        self._stream_memo = (key, answer)
        return answer

    def _compute_next_stream_start(self, line_free_s: float) -> tuple[int, float]:
        assert self._stream_since_s is not None
        delay = self.config.processing_delay_s
        t = max(line_free_s, self._stream_since_s)
        k = self._latest_complete_k(t - delay)
        first = self._latest_complete_k(self._stream_since_s - delay)
        first = 0 if first is None else first + 1  # only scans completed after streaming began
        done = -1 if self._last_streamed_k is None else self._last_streamed_k
        if k is not None and k > done and k >= first:
            return k, t  # the newest complete scan not yet sent goes out at once
        k = max(done + 1, first)
        return k, self._completion_s(k) + delay

    def _enqueue_stream_scan(self, now_s: float) -> bool:
        if self._stream_since_s is None or not self._line.idle:
            return False
        k, at = self._next_stream_start(self._line.free_s)
        if at > now_s:
            return False
        if self._last_streamed_k is not None:
            self.stats.scans_skipped += max(0, k - self._last_streamed_k - 1)
        self._last_streamed_k = k
        self._send_telegram(self._scan_telegram(k), at, kind="scan")
        return True

    def _scan_telegram(self, k: int) -> bytes:
        start = self._scan_start_s(k)
        hits, times = cast_scan(self.world, self._variant, start, self.pose_at, self.tilt_at)
        unit = self._lms_config.unit
        words = self.sensor.words(hits, unit, self._lms_config.measuring_mode)
        indices = None
        if self._lms_config.real_time_indices:
            indices = (k & 0xFF, self._telegram_counter & 0xFF)
        self._telegram_counter += 1
        self.last_scan = EmittedScan(k, start, times, hits.ranges_m, words, unit)
        return encode_measured_values(
            words,
            unit=unit,
            indices=indices,
            address=self._reply_address,
            status=self.faults.scan_status(start, STATUS_OK),
        )

    # -- the line -----------------------------------------------------------------------------
    def _send_byte(self, byte: int, at_s: float, kind: str) -> None:
        self._line.send(Transmission(bytes([byte]), at_s, kind, valid=False))

    def _send_telegram(
        self,
        frame: bytes,
        at_s: float,
        kind: str = "reply",
        on_done: Callable[[float], None] | None = None,
    ) -> None:
        wire, damaged = self.faults.damage_telegram(frame)
        line_kind = "scan" if kind == "scan" else "reply"
        self._line.send(Transmission(wire, at_s, line_kind, valid=not damaged, on_done=on_done))

    def _advance(self, now_s: float) -> None:
        while True:
            self._line.advance(now_s)
            for tx in self._line.take_finished():
                if tx.is_telegram:
                    self.stats.telegrams_sent += 1
                    if tx.valid:
                        self.stats.valid_telegrams_sent += 1
                    if tx.kind == "scan":
                        self.stats.scans_sent += 1
            if not self._enqueue_stream_scan(now_s):
                return
