"""The daemon's reporting: events, logs, STATUSTEXT and residuals on both links.

:class:`Reporter` writes each core event to ``events.jsonl`` and announces it by
STATUSTEXT to the vehicle and the GCS; it holds the flight log (``flight.tlog``, every
packet seen or sent, written once per period) and ``series.csv``; a log that cannot be
written is counted (``log_write_errors``) and the run flies on. :class:`FlightStatus` is
the loop's state the other parts read (the GCS server's status source).
:class:`RelayPort` is what the GCS link sees of the service: the wall clock, the flight
log, the vehicle link and the service's own COMMAND_ACK, never the daemon object.
"""

from __future__ import annotations

__all__ = ["DaemonStats", "FlightStatus", "RESIDUAL_NAMES", "RelayPort", "Reporter", "scheduler_name",
           "status_text"]

import os
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ftc_link.transport import Transport
from ftc_service.control.events import Event, EventLog
from ftc_service.runtime import codec
from ftc_service.runtime.clock import WallClock
from ftc_service.runtime.series import SeriesRecorder
from ftc_service.runtime.tlog import TlogWriter

if TYPE_CHECKING:  # the GCS code is imported only with a GCS link
    from ftc_service.gcs.link import GcsLink
    from ftc_service.gcs.server import GcsServer

RESIDUAL_NAMES = tuple(f"FTC_R{i}" for i in range(1, 7))


@dataclass
class DaemonStats:
    """Counters of one run (also written into the final ``stopped`` event)."""

    periods: int = 0
    missed_periods: int = 0
    foreign: int = 0
    stale: int = 0
    log_write_errors: int = 0
    telemetry_losses: int = 0
    statustexts: int = 0
    core_errors: int = 0
    vehicle_reboots: int = 0
    loop_overruns: int = 0
    longest_stall_s: float = 0.0
    backlog_dropped: int = 0
    realigned: int = 0
    latency_ns: array = field(default_factory=lambda: array("q"))

    def latency_us(self, period_s: float) -> dict[str, float | int | None]:
        """Median, p99 and max of telemetry arrival -> command sent (us), and the number
        of periods whose command left more than one control period after its ATTITUDE."""
        if not self.latency_ns:
            return {"latency_median_us": None, "latency_p99_us": None, "latency_max_us": None,
                    "late_periods": 0}
        lat = np.frombuffer(self.latency_ns, dtype=np.int64) / 1000.0
        return {"latency_median_us": round(float(np.median(lat)), 1),
                "latency_p99_us": round(float(np.percentile(lat, 99)), 1),
                "latency_max_us": round(float(lat.max()), 1),
                "late_periods": int(np.count_nonzero(lat > period_s * 1e6))}


@dataclass
class FlightStatus:
    """The control loop's state the other parts read: the core's mode, telemetry lost,
    the last ATTITUDE stepped (vehicle s) and its arrival (wall s), the first arrival."""

    mode: str | None = None
    telemetry_lost: bool = False
    last_attitude_t: float | None = None
    last_attitude_wall: float | None = None
    first_attitude_wall: float | None = None

    def system_status(self) -> int:
        """MAV_STATE of HEARTBEAT: critical in an emergency or without telemetry."""
        if self.telemetry_lost or self.mode == "emergency":
            return mavlink.MAV_STATE_CRITICAL
        if self.last_attitude_t is None:
            return mavlink.MAV_STATE_STANDBY
        return mavlink.MAV_STATE_ACTIVE


def status_text(event: Event, mode: str | None = None) -> tuple[str, str]:
    """The STATUSTEXT (text, severity) reporting one event; at most 50 characters."""
    kind, m, src = event.kind, event.motor, event.source
    failed = "{" + ",".join(str(x) for x in sorted(event.failed)) + "}"
    if kind == "fault_detected":
        return (f"FTC: fault detected ({src})" if m is None
                else f"FTC: fault detected, motor {m}? ({src})"), "warning"
    if kind == "fault_isolated":
        return f"FTC: motor {m} isolated ({src})", "critical"
    if kind == "mixer_switched":
        lead = f"motor {m} failed, " if m is not None else ""
        return f"FTC: {lead}mixer {failed} active", "critical"
    if kind == "mode_changed":
        new_mode = event.extra.get("mode", mode)
        return f"FTC: mode {new_mode}", "notice"
    if kind in ("degraded_mode", "emergency_mode"):
        return f"FTC: {kind.replace('_', ' ')}, failed {failed}", "critical"
    if kind == "telemetry_lost":
        return "FTC: telemetry lost, not commanding", "critical"
    if kind == "loop_overrun":
        return f"FTC: loop stalled {event.extra.get('stall_s', 0.0):.3f} s", "warning"
    if kind == "resumed":
        return f"FTC: resumed, failed {failed}", "critical" if event.failed else "notice"
    if kind == "telemetry_restored":
        return "FTC: telemetry restored, control resumed", "notice"
    if kind == "core_error":
        return "FTC: control error, safe command", "critical"
    if kind == "vehicle_reboot":
        return "FTC: vehicle time base changed (reboot)", "warning"
    if kind == "mixer_requested":
        return f"FTC: mixer {failed} requested", "warning"
    if kind == "mixer_unconfirmed":
        return f"FTC: mixer {failed} NOT confirmed", "critical"
    if kind == "mixer_mismatch":
        return f"FTC: autopilot flies mixer {failed}, re-asserting", "critical"
    if kind == "unflyable_set":
        return f"FTC: {failed} unflyable: {event.extra.get('action', '?')}", "emergency"
    if kind == "isolation_rejected":
        return f"FTC: isolation of motor {m} rejected", "warning"
    return f"FTC: {kind.replace('_', ' ')}", "info"


def scheduler_name() -> str:
    """The calling thread's scheduling policy: ``"fifo:PRIORITY"``, ``"other"``, ..."""
    try:
        policy = os.sched_getscheduler(0)
    except (AttributeError, OSError):
        return "unknown"
    if policy in (getattr(os, "SCHED_FIFO", None), getattr(os, "SCHED_RR", None)):
        name = "fifo" if policy == os.SCHED_FIFO else "rr"
        return f"{name}:{os.sched_getparam(0).sched_priority}"
    return {getattr(os, "SCHED_OTHER", 0): "other"}.get(policy, str(policy))


class Reporter:
    """Events, logs and the service's own packets to both links.

    Parameters
    ----------
    vehicle:
        The vehicle link.
    encoder:
        The service's packer (one sequence for everything it sends as itself).
    clock:
        Wall clock (tlog stamps).
    stats, status:
        The run's counters and the loop's state (the mode names the texts).
    log_dir:
        Where ``events.jsonl``, ``flight.tlog`` and ``series.csv`` go; None writes no files.
    core:
        The control core (what ``series.csv`` records).
    residual_report_hz:
        NAMED_VALUE_FLOAT rate of the residuals (0: none).
    log:
        Where progress lines go.

    ``gcs`` and ``gcs_server`` are the GCS link and its server, set when there is one.
    """

    def __init__(self, vehicle: Transport, encoder: codec.Encoder, clock: WallClock, stats: DaemonStats,
                 status: FlightStatus, log_dir: Path | None, core: Any, residual_report_hz: float,
                 log: Callable[[str], None]) -> None:
        self.vehicle = vehicle
        self.encoder = encoder
        self.clock = clock
        self.stats = stats
        self.status = status
        self.log = log
        self.events: EventLog | None = None
        self.tlog: TlogWriter | None = None
        if log_dir is not None:
            self.events = EventLog(Path(log_dir) / "events.jsonl")
            self.tlog = TlogWriter(Path(log_dir) / "flight.tlog")
        # the report's time series (residuals, modes, commands): ftc_service.runtime.series
        self.series = SeriesRecorder.for_core(log_dir, core) if log_dir is not None else None
        self.gcs: GcsLink | None = None
        self.gcs_server: GcsServer | None = None
        self.announced_failed: tuple[int, ...] = ()
        self._next_residual_t = 0.0
        self._residual_period = 1.0 / residual_report_hz if residual_report_hz > 0 else None

    def log_packet(self, packet: bytes | bytearray) -> None:
        """Queue one packet seen or sent for the flight log (none without a log)."""
        if self.tlog is not None:
            self.tlog.add(self.clock.time_usec(), packet)

    def send_both(self, packet: bytes) -> None:
        """Send one of the service's own packets to the vehicle (and log it); the GCS gets
        its own copy from the GCS server, under the identity of that link."""
        self.vehicle.send_nowait(packet)
        if self.gcs is not None and self.gcs_server is None:
            self.gcs.forward_to_gcs(packet)
        if self.tlog is not None:
            self.tlog.add(self.clock.time_usec(), packet)

    def report(self, event: Event) -> None:
        """Write an event to events.jsonl and announce it by STATUSTEXT."""
        if self.events is not None:
            try:
                self.events.write(event)
            except OSError as err:
                self.log_write_failed(err)
        if event.kind == "mixer_switched" and event.motor is None:
            new = set(event.failed) - set(self.announced_failed)
            if len(new) == 1:  # name the motor in the text, as docs/daemon.md ("Reports") shows
                event = Event(event.t_s, event.kind, new.pop(), event.failed, event.source, event.extra)
            self.announced_failed = tuple(event.failed)
        text, severity = status_text(event, self.status.mode)
        for packet in self.encoder.statustexts(text, severity):
            self.send_both(packet)
        if self.gcs_server is not None:
            self.gcs_server.statustext(text, severity)
        self.stats.statustexts += 1

    def text(self, text: str, severity: str) -> None:
        """One STATUSTEXT of the service's own (cut to 50 characters on the vehicle link)."""
        self.send_both(self.encoder.statustext(text[:50], severity))
        if self.gcs_server is not None:
            self.gcs_server.statustext(text, severity)

    def flush_tlog(self) -> None:
        """Write the queued flight-log packets; a failed write is counted, never fatal."""
        tlog = self.tlog
        if tlog is None:
            return
        try:
            tlog.flush()
        except OSError as err:
            tlog.discard()  # those packets are lost; do not retry them forever
            self.log_write_failed(err)

    def log_write_failed(self, err: OSError) -> None:
        """Flying on matters more than the logs: count it, say it once (exit code 1)."""
        if not self.stats.log_write_errors:
            self.log(f"cannot write the logs ({err}); flying on without them")
        self.stats.log_write_errors += 1

    def residuals(self, t_s: float, residuals: np.ndarray) -> None:
        """NAMED_VALUE_FLOAT FTC_R1..R6 to both links, at ``residual_report_hz``."""
        if self._residual_period is None or t_s < self._next_residual_t:
            return
        self._next_residual_t = t_s + self._residual_period
        encode = self.encoder.named_value_float
        server = self.gcs_server
        for name, value in zip(RESIDUAL_NAMES, residuals.tolist()):
            self.send_both(encode(t_s, name, value))
            if server is not None:
                server.send(mavlink.MAVLink_named_value_float_message(
                    int(t_s * 1000.0 + 0.5), name.encode("ascii"), float(value)))


class RelayPort:
    """The service as the GCS link sees it (:class:`ftc_service.gcs.link.RelayPort`):
    the reporter's clock and flight log, the vehicle link, the service's own acks."""

    def __init__(self, reporter: Reporter) -> None:
        self._reporter = reporter

    def monotonic(self) -> float:
        return self._reporter.clock.monotonic()

    def log_packet(self, packet: bytes | bytearray) -> None:
        self._reporter.log_packet(packet)

    def flush_log(self) -> None:
        self._reporter.flush_tlog()

    def to_vehicle(self, packet: bytes | bytearray) -> None:
        self._reporter.vehicle.send_nowait(packet)

    def service_ack(self, command: int, result: int, target_system: int, target_component: int) -> bytes:
        return self._reporter.encoder.command_ack(command, result, target_system, target_component)
