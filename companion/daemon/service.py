"""The asyncio edge of the daemon: opens the devices, runs the tasks, stops cleanly.

One process, one event loop, tasks under a TaskGroup: one per scanner (initialise, then
``async for scan``: each complete scan goes straight to :meth:`DaemonCore.on_scan`), the tilt
encoder's reader, the MAVLink link's own timer (inside the link), a 20 Hz tick (health, recorder
flush, systemd watchdog and status) and the stop waiter (SIGTERM/SIGINT).

Stopping (SIGTERM, or a task failing): the policy stops commanding and the link is asked to hand
back; the link gets up to ``HAND_BACK_WAIT_S`` to see the previous mode again; the scanners stop
streaming; the recording is closed (a complete, indexed MCAP); exit code 0 for a requested stop.

The recording never stops protection: one that cannot start (a full or read-only disk) or fails
mid-flight or at close is logged, announced once ("SP: recording stopped") and dropped
(:class:`~companion.daemon.core.SafeRecorder`), and the service carries on.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import gc
import json
import logging
import os
import signal
import time
from collections.abc import Awaitable, Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from companion import __version__
from companion.autopilot import open_link
from companion.autopilot.link import AutopilotLink
from companion.autopilot.settings import LinkSettings, load_signing_key
from companion.autopilot.transports import ByteTransport, parse_url
from companion.config import (
    Config,
    ScannerConfig,
    escapes_warning,
    recorded_config,
    refuse_unsafe_escapes,
    resolved_escapes,
    stream_rate_problem,
)
from companion.daemon.core import DaemonCore, SafeRecorder
from companion.daemon.sdnotify import Notifier
from companion.daemon.stages import bind_parameters, build_stages, encoder_scanner
from companion.daemon.taps import TappedTransport
from companion.errors import ConfigError, RecordingError, SelfProtectError
from companion.jit import KERNELS
from companion.recording import Recorder, prune_recordings, recording_path, topics
from drivers.encoder.frame import EncoderFrameFormat
from drivers.encoder.history import TiltHistoryConfig
from drivers.encoder.reader import EncoderReader, open_bus
from drivers.lms2xx.client import Lms2xxClient
from drivers.lms2xx.client_options import Lms2xxOptions
from drivers.lms2xx.status_byte import status_brief
from drivers.lms2xx.transport import (
    Lms2xxTransport,
    TransportConfig,
    parse_host_port,
    transport_from_config,
)

log = logging.getLogger(__name__)

TICK_S = 0.05
HAND_BACK_WAIT_S = 1.5
CONNECT_RETRY_MAX_S = 8.0
MB = 1_000_000  # recording.max_total_mb / min_free_mb are decimal megabytes
GC_THRESHOLDS = (20_000, 50, 100)
"""The collector's thresholds once running (CPython's default: 700, 10, 10). Per scan the
pipeline makes a few thousand short-lived objects, nearly all freed by reference counting; with
the default, a young-generation collection ran every few scans and an older one every few dozen,
each landing in the middle of some scan. Fewer, and with the start-up objects frozen out of every
collection (:func:`tune_gc`), the pauses are rarer and shorter. Cyclic garbage is still freed,
a young collection every few scans instead of every scan or two."""


def tune_gc() -> None:
    """After start-up: collect once, freeze what exists (modules, config, the built stages: never
    garbage, so never scanned again) and raise the thresholds (:data:`GC_THRESHOLDS`)."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(*GC_THRESHOLDS)


def scanner_options(sc: ScannerConfig) -> Lms2xxOptions:
    """The client options for one configured scanner."""
    return Lms2xxOptions(
        baud=sc.baud,
        target_baud=sc.target_baud,
        angle_deg=sc.angle_deg,
        resolution_cdeg=round(sc.resolution_deg * 100),
        unit=sc.unit,
        measuring_mode=sc.measuring_mode,
        tcp_baud_policy=sc.tcp_baud_policy,
    )


def scanner_transport_config(sc: ScannerConfig) -> TransportConfig:
    if sc.tcp is not None:
        host, port = parse_host_port(sc.tcp)
        return TransportConfig(kind="tcp", host=host, port=port)
    return TransportConfig(kind="serial", device=sc.port, baud=sc.baud or 9600)


def validate_stages(config: Config) -> None:
    """Build every pure stage once, so a bad value stops `run --check` and the start alike.

    The signing key file is read here too: the link cannot start without it, so `run --check`
    must fail on it as the start would, naming the key."""
    refuse_unsafe_escapes(config)
    build_stages(config)
    LinkSettings.from_config(config.autopilot, config.health)
    for sc in config.scanner:
        scanner_options(sc)
        scanner_transport_config(sc)
    key_file = config.autopilot.signing_key_file
    if key_file is not None:
        try:
            load_signing_key(key_file)
        except ConfigError as exc:
            raise ConfigError(f"autopilot.signing_key_file: {exc}") from exc


def device_warnings(config: Config) -> list[str]:
    """What `run --check` can see is not there yet: a serial device that does not exist.

    Warnings, not errors: the service waits for a missing device (it retries the scanner's port
    and the link's UART), and install.sh checks the configuration before the adapter is plugged
    in or the udev rule is installed."""
    out: list[str] = []
    for i, sc in enumerate(config.scanner):
        if sc.port is not None and not os.path.exists(sc.port):
            out.append(
                f"scanner[{i}].port: {sc.port} does not exist (yet): the service will keep "
                "retrying it; is the adapter plugged in, the udev rule installed "
                "(deploy/99-lms291.rules) and the path right?"
            )
    endpoint = parse_url(config.autopilot.url)
    if endpoint.scheme == "serial" and not os.path.exists(endpoint.host):
        out.append(
            f"autopilot.url: serial device {endpoint.host} does not exist (yet): the link will "
            "keep retrying it"
        )
    return out


class RecordingEncoderReader(EncoderReader):
    """The encoder reader, with every frame recorded before it is decoded."""

    recorder: SafeRecorder | None = None

    def feed(self, msg: can.Message, received_s: float) -> None:
        if self.recorder is not None:
            self.recorder.can_frame(
                msg.arbitration_id,
                bytes(msg.data),
                received_s,
                is_extended_id=bool(msg.is_extended_id),
            )
        super().feed(msg, received_s)


@dataclass(slots=True)
class Devices:
    """Injected edges (the --fast simulator's in-memory pipes); None = open what config says."""

    scanner_transports: dict[str, Callable[[], Lms2xxTransport]] | None = None
    link_transport: ByteTransport | None = None
    encoder_bus: can.BusABC | None = None
    # feeds frames into the reader itself (in-memory); replaces the reader's own bus task
    encoder_pump: Callable[[EncoderReader], Coroutine[Any, Any, None]] | None = None
    sleep: Callable[[float], Awaitable[None]] = asyncio.sleep
    signals: bool = True  # install SIGTERM/SIGINT handlers
    # tune the garbage collector for latency (:func:`tune_gc`); None: when ``signals`` (a real
    # service process, not one of many runs in a simulator or a test process)
    tune_gc: bool | None = None


def monotonic_s() -> float:
    """The service's clock: time.monotonic() cut to whole nanoseconds.

    A recording stores times in nanoseconds; a clock with finer bits would let a threshold
    met at the very instant in flight fall one scan later in replay. Whole nanoseconds survive
    the round trip exactly, so replay reproduces every decision.
    """
    return time.monotonic_ns() / 1e9


class Service:
    """The daemon. ``await Service(config).run()`` returns the exit code."""

    def __init__(
        self,
        config: Config,
        *,
        record_file: str | None = None,
        clock: Callable[[], float] = monotonic_s,
        notifier: Notifier | None = None,
        devices: Devices | None = None,
    ) -> None:
        refuse_unsafe_escapes(config)  # (here too: a service built in code, as sim --fast)
        self.config = config
        self.clock = clock
        self.devices = devices or Devices()
        self.notifier = notifier or Notifier()
        self.record_file = record_file
        self.recorder: SafeRecorder | None = None
        self.recording_error: str | None = None  # why the recording could not start
        self.core: DaemonCore | None = None
        self.link: AutopilotLink | None = None
        self.clients: dict[str, Lms2xxClient] = {}
        self._stop = asyncio.Event()
        self.stop_reason = ""

    # -- construction ----------------------------------------------------------------------------
    def _open_recorder(self) -> SafeRecorder | None:
        """The recording, or None. A recording that cannot start (a full or read-only disk) is
        logged and remembered, never fatal: protection matters more than its log."""
        try:
            recorder = self._create_recorder()
        except (RecordingError, OSError) as exc:
            self.recording_error = str(exc) or type(exc).__name__
            log.error("no recording this run: %s", self.recording_error)
            return None
        return None if recorder is None else SafeRecorder(recorder)

    def _create_recorder(self) -> Recorder | None:
        rec = self.config.recording
        if not rec.enabled and self.record_file is None:
            return None
        if self.record_file is not None:
            path = Path(self.record_file)
        else:
            if Path(rec.dir).is_dir():
                try:
                    # oldest first, by count, total size and free space: a full disk must not
                    # stop this run's recording
                    prune_recordings(
                        rec.dir,
                        rec.keep_files,
                        max_total_bytes=round(rec.max_total_mb * MB),
                        min_free_bytes=round(rec.min_free_mb * MB),
                        new_files=1,  # keep_files counts this run's recording
                    )
                except OSError as exc:
                    log.warning("old recordings in %s not pruned: %s", rec.dir, exc)
            path = recording_path(rec.dir, wall_time_s=time.time())
        meta = {
            "version": __version__,
            "config": json.dumps(recorded_config(self.config)),
            # how the recorded /mavlink/rx pieces were delivered: replay parses them the same way
            topics.MAVLINK_DATAGRAMS_KEY: "1" if self._link_delivers_datagrams() else "0",
            "wall_start_s": repr(time.time()),
            "clock_start_s": repr(self.clock()),
        }
        recorder = Recorder(
            path,
            clock=self.clock,
            chunk_size_bytes=rec.chunk_size_bytes,
            flush_interval_s=rec.flush_interval_s,
            compression=rec.compression,
            metadata=meta,
        )
        log.info("recording to %s", path)
        return recorder

    def _link_delivers_datagrams(self) -> bool:
        """Whether the autopilot link's transport delivers whole frames per read (UDP, memory)
        or a byte stream (serial, TCP): the injected one's, else the configured URLs'."""
        injected = self.devices.link_transport
        if injected is not None:
            return bool(injected.datagrams)
        return LinkSettings.from_config(
            self.config.autopilot, self.config.health
        ).delivers_datagrams

    def _scanner_transport_factory(self, sc: ScannerConfig) -> Callable[[], Lms2xxTransport]:
        tcfg = scanner_transport_config(sc)
        recorder = self.recorder
        injected = (self.devices.scanner_transports or {}).get(sc.name)

        def factory() -> Lms2xxTransport:
            inner = injected() if injected is not None else transport_from_config(tcfg)
            if recorder is None:
                return inner
            rx, tx = topics.scanner_rx(sc.name), topics.scanner_tx(sc.name)

            def tap(direction: str, data: bytes, t: float) -> None:
                recorder.raw(rx if direction == "rx" else tx, data, t)

            return TappedTransport(inner, tap, self.clock, coalesce=True)

        return factory

    # -- tasks -----------------------------------------------------------------------------------
    async def _scanner_task(self, sc: ScannerConfig, core: DaemonCore) -> None:
        client = Lms2xxClient(
            self._scanner_transport_factory(sc),
            scanner_options(sc),
            clock=self.clock,
            sleep=self.devices.sleep,
        )
        self.clients[sc.name] = client
        delay = 0.25
        while True:
            try:
                info = await client.connect()
                break
            except SelfProtectError as exc:
                log.error(
                    "scanner %s (%s): %s; retrying in %.1f s", sc.name, sc.endpoint(), exc, delay
                )
                await self.devices.sleep(delay)
                delay = min(delay * 2, CONNECT_RETRY_MAX_S)
        log.info(
            "scanner %s: %s, %s baud, %d deg / %.2f deg, %s",
            sc.name,
            info.device_type,
            info.baud,
            info.angle_deg,
            info.resolution_cdeg / 100,
            info.unit,
        )
        slow = stream_rate_problem(sc, self.config.scanner.index(sc), info.baud)
        if slow is not None:
            log.error("%s", slow)
            self._record_event("scanner_too_slow", slow, scanner=sc.name, baud=info.baud)
        first = True
        try:
            scans = client.scans()
            async with contextlib.aclosing(scans):
                async for scan in scans:
                    if first:
                        first = False
                        self._record_event(
                            "scanner_streaming",
                            f"{sc.name} streaming",
                            scanner=sc.name,
                            scan_s=scan.received_s,
                            measuring_mode=info.measuring_mode,
                            device_type=info.device_type,
                        )
                    core.on_scan(sc.name, scan)
        finally:
            # On a stop, _shutdown closes the scanners, after the hand-back: closing one here
            # first would hold the hand-back up for as long as a scanner takes to answer its
            # stop (retried, seconds when it is mute), with the vehicle in OFFBOARD/GUIDED and
            # no setpoints. On an error (the task group's others are cancelled) it closes here.
            if not self._stop.is_set():
                await client.close()

    def _scan_cause(self, name: str) -> str | None:
        """Why scanner ``name``'s scans are missing, when its client knows: every scan since
        the last one delivered withheld for its status byte ("LMS error 0x43")."""
        client = self.clients.get(name)
        if client is None:
            return None
        health = client.health
        status = health.last_flagged_status
        if not health.withheld_in_a_row or status is None:
            return None
        return f"LMS {status_brief(status)}"

    def _record_event(self, kind: str, text: str, **extra: Any) -> None:
        if self.recorder is not None:
            now = self.clock()
            self.recorder.json(
                topics.EVENTS, {"time_s": now, "kind": kind, "text": text, **extra}, now
            )

    async def _tick_task(self, core: DaemonCore) -> None:
        while True:
            core.tick()
            await self.devices.sleep(TICK_S)

    async def _stop_task(self, core: DaemonCore) -> None:
        await self._stop.wait()
        # Hand back first, before the task group's other tasks are cancelled and the scanners
        # closed: the link's own tasks carry the DO_SET_MODE while the rest winds down.
        core.shutdown()
        raise _StopRequestedError(self.stop_reason)

    def request_stop(self, reason: str) -> None:
        if self._stop.is_set():
            # a second SIGTERM/SIGINT: the stop is under way (hand-back, scanners, recording),
            # bounded by HAND_BACK_WAIT_S and the closes' timeouts; say so rather than nothing
            log.warning(
                "%s: already stopping (%s): handing back and closing the recording first",
                reason,
                self.stop_reason,
            )
            return
        self.stop_reason = reason
        self._stop.set()

    # -- run -------------------------------------------------------------------------------------
    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        # each signal's handler before ours: put back once stopped (see _restore_signals)
        installed: list[tuple[signal.Signals, Any]] = []
        for sig in (signal.SIGTERM, signal.SIGINT) if self.devices.signals else ():
            previous = signal.getsignal(sig)
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self.request_stop, signal.Signals(sig).name)
                installed.append((sig, previous))
        cfg = self.config
        self.recorder = self._open_recorder()
        settings = LinkSettings.from_config(cfg.autopilot, cfg.health)
        link = open_link(settings, clock=self.clock, transport=self.devices.link_transport)
        self.link = link
        if self.recorder is not None:
            recorder = self.recorder

            def mav_tap(direction: str, t: float, data: bytes) -> None:
                recorder.raw(topics.MAVLINK_RX if direction == "in" else topics.MAVLINK_TX, data, t)

            link.add_tap(mav_tap)
        reader: RecordingEncoderReader | None = None
        histories = {}
        if cfg.encoder is not None:
            enc = cfg.encoder
            kwargs = {} if enc.port is None else {"port": enc.port}
            bus = self.devices.encoder_bus or open_bus(enc.interface, enc.channel, **kwargs)
            fmt = EncoderFrameFormat.from_mapping(enc.frame_format_mapping())
            reader = RecordingEncoderReader(
                bus, fmt, self.clock, TiltHistoryConfig(silence_s=enc.silent_after_s)
            )
            reader.recorder = self.recorder
            name = encoder_scanner(cfg)
            assert name is not None
            histories[name] = reader.history
        stages = build_stages(cfg, tilt_histories=histories)
        bind_parameters(link.parameters, stages, cfg)

        def encoder_last() -> float | None:
            if reader is None:
                return None
            last = reader.history.last
            return None if last is None else last[0]

        core = DaemonCore(
            pipeline=stages.pipeline,
            health=stages.health,
            link=link,
            clock=self.clock,
            geometry=stages.geometry,
            recorder=self.recorder,
            notifier=self.notifier,
            encoder_last_s=encoder_last if reader is not None else None,
            obstacle_distance_rate_hz=cfg.health.obstacle_distance_rate_hz,
            status_rate_s=cfg.health.status_rate_s,
            scan_cause=self._scan_cause,
        )
        self.core = core
        tune = self.devices.tune_gc
        if tune or (tune is None and self.devices.signals):
            tune_gc()
        code = 0
        try:
            await link.connect()
            if self.recording_error is not None:
                core.recording_stopped(self.recording_error)
            self.notifier.ready(f"{cfg.mode}: link {cfg.autopilot.url} open, scanners starting")
            log.info(
                "selfprotect %s running in %s mode (autopilot %s, %d compiled kernels, "
                "escapes %s (%s))",
                __version__,
                cfg.mode,
                cfg.autopilot.url,
                len(KERNELS),
                *resolved_escapes(cfg),
            )
            unsafe = escapes_warning(cfg)
            if unsafe is not None:
                log.warning("%s", unsafe)
            try:
                async with asyncio.TaskGroup() as tg:
                    for sc in cfg.scanner:
                        tg.create_task(self._scanner_task(sc, core), name=f"scanner-{sc.name}")
                    if reader is not None:
                        pump = self.devices.encoder_pump
                        job = reader.run() if pump is None else pump(reader)
                        tg.create_task(job, name="encoder")
                    tg.create_task(self._tick_task(core), name="tick")
                    tg.create_task(self._stop_task(core), name="stop")
            except* _StopRequestedError:
                log.warning("stop requested (%s)", self.stop_reason)
            except* SelfProtectError as group:
                for exc in group.exceptions:
                    log.error("stopping on error: %s", exc)
                code = 1
        finally:
            self.notifier.stopping(f"stopping ({self.stop_reason or 'error'})")
            await self._shutdown(core, link)
            _restore_signals(loop, installed)
        return code

    @property
    def stopping(self) -> bool:
        """A stop was requested (a signal, or request_stop)."""
        return self._stop.is_set()

    async def _shutdown(self, core: DaemonCore, link: AutopilotLink) -> None:
        core.shutdown()
        loop = asyncio.get_running_loop()
        deadline = loop.time() + HAND_BACK_WAIT_S
        while link.takeover_phase.value in ("entering", "active", "restoring"):
            if loop.time() >= deadline:
                log.warning("hand-back not confirmed within %.1f s", HAND_BACK_WAIT_S)
                break
            await self.devices.sleep(0.02)
        for name, client in self.clients.items():
            try:
                await asyncio.wait_for(client.close(), 2.0)
            except (SelfProtectError, OSError, TimeoutError) as exc:
                log.warning("scanner %s did not close cleanly: %s", name, exc)
        with contextlib.suppress(SelfProtectError, OSError):
            await link.close()
        if self.recorder is not None:
            core.record_timers(self.clock(), None)  # (the hand-back's timer runs)
            self.recorder.close()  # logs, never raises: a requested stop still exits 0
        log.info("stopped: %s", core.status_line())
        self.notifier.close()


def _restore_signals(
    loop: asyncio.AbstractEventLoop, installed: list[tuple[signal.Signals, Any]]
) -> None:
    """Put back the handlers the service found. Left to the loop, its close would set SIG_DFL:
    a second SIGTERM arriving after the stop, while the process exits, would then kill it with
    status 143 instead of the stop's 0 (`selfprotect run` installs a handler that ignores it)."""
    for sig, previous in installed:
        loop.remove_signal_handler(sig)
        if previous is not None:
            signal.signal(sig, previous)


class _StopRequestedError(Exception):
    """Raised inside the TaskGroup to end every task on SIGTERM/SIGINT."""


def config_summary(config: Config) -> dict[str, Any]:
    """A short, JSON-ready description (for logs and `run --check`)."""
    return {
        "mode": config.mode,
        "autopilot": dataclasses.asdict(config.autopilot),
        "scanners": [sc.endpoint() for sc in config.scanner],
    }
