"""The asyncio service behind ``ftc run``: telemetry in, motor commands out.

One control period is driven by one ATTITUDE message from the vehicle: position and
ESC samples that arrived before it are handed to the core as they come, then the
ATTITUDE sample, then ``core.step(t_s)`` at the message's vehicle time, and the eight
normalised thrusts leave at once as SET_ACTUATOR_CONTROL_TARGET (group 0). In lockstep
the vehicle waits for that command before it advances, so the run is deterministic.

Around the loop:

- HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) on both links every ``heartbeat_period_s`` of
  wall time, the first one at start so a lockstep SITL sends its first frame;
- each core event goes to ``events.jsonl`` (flushed per line) and as STATUSTEXT to the
  vehicle and the GCS; residuals as NAMED_VALUE_FLOAT at ``residual_report_hz``;
- every packet seen or sent goes to ``flight.tlog``, written once per period; a log
  that cannot be written (disk full) is counted (``log_write_errors``) and the loop
  flies on, ending with exit code 1;
- the GCS link (:mod:`ftc_service.gcs`) relays between ground station and vehicle;
- ATTITUDE silent for ``telemetry_timeout_s`` of wall time: ``telemetry_lost`` is
  reported and no commands are sent (flying blind is worse than the vehicle's own
  failsafe); the loop resumes with ``telemetry_restored`` when telemetry returns;
- packets from other systems, malformed datagrams and telemetry with a NaN or infinite
  value (it would poison the observer and the controller for good) are counted and
  dropped; so is an ATTITUDE not newer than the last one (a repeat, a replay, a late one);
- every sample passes :class:`ftc_service.inputs.InputGate` first: the guarded control
  clock (only ATTITUDE moves it; a jump ahead is quarantined, a new time base adopted only
  after ``clock_reboot_samples`` agreeing samples: event ``vehicle_reboot``) and the
  physical ranges; drops are counted per reason (``input_drops``);
- an exception inside a control period is event ``core_error`` and a safe command
  (:class:`ftc_service.safety.SafeCommand`); nothing received ends the loop.

:meth:`Daemon.request_stop` (SIGINT/SIGTERM in ``ftc run``) ends it cleanly: motors off
if the vehicle is on the ground, a last STATUSTEXT, a ``stopped`` event with the link
counters and loop latency, logs closed.
"""

from __future__ import annotations

import asyncio
import math
import os
import sys
import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ftc_service import codec
from ftc_service.clock import ClockVerdict, SystemClock, VehicleClock, WallClock
from ftc_service.errors import TransportClosed
from ftc_service.events import Event, EventLog
from ftc_service.gcs import GcsLink
from ftc_service.inputs import InputGate
from ftc_service.safety import SafeCommand
from ftc_service.telemetry import AttitudeSample, EscSample, PositionSample  # noqa: F401
from ftc_service.tlog import TlogWriter
from ftc_service.transport import Transport

GROUND_MODES = frozenset({"ground", "landed"})
#: Consecutive vehicle HEARTBEATs with the other lockstep flag before the clock follows it.
LOCKSTEP_VOTES = 3
RESIDUAL_NAMES = tuple(f"FTC_R{i}" for i in range(1, 7))


class Core(Protocol):
    """What the daemon needs of :class:`ftc_service.core.FlightCore`."""

    failed: tuple[int, ...]

    def on_attitude(self, sample: AttitudeSample) -> None: ...
    def on_position(self, sample: PositionSample) -> None: ...
    def on_esc(self, sample: EscSample) -> None: ...
    def step(self, t_s: float) -> Any: ...
    airframe: Any
    table: Any
    def resume(self, t_s: float) -> None: ...


@dataclass(frozen=True, slots=True)
class DaemonOptions:
    """The daemon's own settings (the link and reporting part of ``DaemonSettings``)."""

    control_period_s: float = 0.005
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    vehicle_system_id: int = 1
    vehicle_component_id: int = 1
    telemetry_timeout_s: float = 0.5
    heartbeat_period_s: float = 1.0
    residual_report_hz: float = 5.0
    stop_at_s: float | None = None
    clock_jump_tolerance_s: float = 0.1
    clock_reboot_samples: int = 10
    gcs_profile: str = "lan"
    gcs_allow_inject: bool = False

    @classmethod
    def from_settings(cls, settings: Any) -> "DaemonOptions":
        """Pick the fields from a :class:`ftc_service.config.DaemonSettings`."""
        return cls(control_period_s=settings.core.control_period_s,
                   system_id=settings.system_id, component_id=settings.component_id,
                   vehicle_system_id=settings.vehicle_system_id,
                   vehicle_component_id=settings.vehicle_component_id,
                   telemetry_timeout_s=settings.telemetry_timeout_s,
                   heartbeat_period_s=settings.heartbeat_period_s,
                   residual_report_hz=settings.residual_report_hz,
                   stop_at_s=settings.stop_at_s,
                   clock_jump_tolerance_s=settings.clock_jump_tolerance_s,
                   clock_reboot_samples=settings.clock_reboot_samples,
                   gcs_profile=settings.gcs_profile, gcs_allow_inject=settings.gcs_allow_inject)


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
    if kind == "telemetry_restored":
        return "FTC: telemetry restored, control resumed", "notice"
    if kind == "core_error":
        return "FTC: control error, safe command", "critical"
    if kind == "vehicle_reboot":
        return "FTC: vehicle time base changed (reboot)", "warning"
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


class Daemon:
    """The service: one vehicle link, an optional GCS link, the control core.

    Parameters
    ----------
    core:
        The control core (:class:`ftc_service.core.FlightCore`), ready to step.
    vehicle:
        The vehicle link.
    options:
        Ids, timeouts and report rates.
    gcs:
        The ground-station link, or None.
    clock:
        Wall clock (heartbeat, telemetry timeout, tlog stamps); the host's by default.
    log_dir:
        Where ``events.jsonl`` and ``flight.tlog`` go; None writes no files.
    log:
        Where progress lines go (stderr by default).
    """

    def __init__(self, core: Core, vehicle: Transport, options: DaemonOptions | None = None, *,
                 gcs: Transport | None = None, clock: WallClock | None = None,
                 log_dir: Path | None = None, log: Callable[[str], None] | None = None) -> None:
        self.core = core
        self.vehicle = vehicle
        self.options = opts = options or DaemonOptions()
        self.clock = clock or SystemClock()
        self.encoder = codec.Encoder(opts.system_id, opts.component_id,
                                     opts.vehicle_system_id, opts.vehicle_component_id)
        self.vehicle_clock = VehicleClock(opts.control_period_s, opts.clock_jump_tolerance_s,
                                          opts.clock_reboot_samples)
        self.inputs = InputGate(core.airframe, self.vehicle_clock)
        self.safe = SafeCommand(core.airframe, core.table)
        self._lockstep_votes = 0
        # the transports' receive stamps are host time: use them with the host's clock only
        self._rx_stamps = isinstance(self.clock, SystemClock)
        self.stats = DaemonStats()
        self.exit_code = 0
        self.stop_reason: str | None = None
        self.mode: str | None = None
        self.telemetry_lost = False
        self._log = log or (lambda line: print(f"ftc run: {line}", file=sys.stderr, flush=True))
        self.events: EventLog | None = None
        self.tlog: TlogWriter | None = None
        if log_dir is not None:
            self.events = EventLog(Path(log_dir) / "events.jsonl")
            self.tlog = TlogWriter(Path(log_dir) / "flight.tlog")
        self.gcs = GcsLink(gcs, self) if gcs is not None else None
        self._esc = codec.EscAssembler()
        self._last_attitude_wall: float | None = None
        self._first_attitude_wall: float | None = None
        self._last_attitude_t: float | None = None
        self._next_residual_t = 0.0
        self._residual_period = 1.0 / opts.residual_report_hz if opts.residual_report_hz > 0 else None
        self._stop = asyncio.Event()
        self._vehicle_seen = False
        self._announced_failed: tuple[int, ...] = ()
        self._handlers: dict[str, Callable[[Any], None]] = {
            "ATTITUDE": self._on_attitude,
            "LOCAL_POSITION_NED": self._on_position,
            "ESC_STATUS": self._on_esc_status,
            f"UNKNOWN_{codec.MSG_ID_ESC_STATUS}": self._on_esc_status,
            "HEARTBEAT": self._on_heartbeat,
        }

    # ---------------------------------------------------------------- the run
    async def run(self) -> int:
        """Serve until :meth:`request_stop` or a failure; return the exit code (0 or 1)."""
        self._stop = asyncio.Event()
        tasks = [asyncio.create_task(self._vehicle_loop(), name="vehicle"),
                 asyncio.create_task(self._heartbeat_loop(), name="heartbeat"),
                 asyncio.create_task(self._watchdog_loop(), name="watchdog")]
        if self.gcs is not None:
            tasks.append(asyncio.create_task(self.gcs.run(), name="gcs"))
        for task in tasks:
            task.add_done_callback(self._task_done)
        try:
            await self._stop.wait()
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            self._shutdown()
        return self.exit_code

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask the run to end cleanly (safe to call from a signal handler, twice too)."""
        if self.stop_reason is None:
            self.stop_reason = reason
        self._stop.set()

    def _task_done(self, task: asyncio.Task) -> None:
        if task.cancelled() or self._stop.is_set():
            return
        err = task.exception()
        if err is None or isinstance(err, TransportClosed):
            self.request_stop(f"{task.get_name()} link closed")
            return
        self.exit_code = 1
        self._log(f"internal error in the {task.get_name()} task: {err!r}")
        self.request_stop(f"error: {err!r}")

    # ------------------------------------------------------------ vehicle side
    async def _vehicle_loop(self) -> None:
        recv = self.vehicle.recv
        handle = self.on_vehicle_message
        while True:
            handle(await recv())

    def on_vehicle_message(self, msg: mavlink.MAVLink_message) -> None:
        """Log, relay and dispatch one message from the vehicle link."""
        buf = msg.get_msgbuf()
        tlog = self.tlog
        if tlog is not None:
            tlog.add(self.clock.time_usec(), buf)
        if codec.header_ids(buf)[1] != self.options.vehicle_system_id:
            self.stats.foreign += 1
            return
        if self.gcs is not None:
            self.gcs.forward_to_gcs(buf)
        handler = self._handlers.get(msg.get_type())
        if handler is not None:
            try:
                handler(msg)
            except Exception as err:  # nothing received may end the loop
                self._core_error(self._vehicle_time(), err)

    def _on_heartbeat(self, msg: mavlink.MAVLink_heartbeat_message) -> None:
        if msg.get_srcComponent() != self.options.vehicle_component_id:
            return
        # the SITL's lockstep flag (custom_mode bit 0); other autopilots (ArduPilot, PX4) put
        # their flight mode in custom_mode, and a real vehicle is never in lockstep
        lockstep = msg.autopilot == mavlink.MAV_AUTOPILOT_GENERIC and bool(msg.custom_mode & 1)
        clock = self.vehicle_clock
        if not self._vehicle_seen:
            self._vehicle_seen = True
            clock.lockstep = lockstep
            self._log(f"vehicle {msg.get_srcSystem()}/{msg.get_srcComponent()} found "
                      f"(MAV_TYPE {msg.type}, {'lockstep' if lockstep else 'realtime'})")
        elif lockstep != clock.lockstep:
            # one forged HEARTBEAT must not change how the clock is predicted
            self._lockstep_votes += 1
            if self._lockstep_votes >= LOCKSTEP_VOTES:
                clock.lockstep = lockstep
                self._lockstep_votes = 0
        else:
            self._lockstep_votes = 0

    def _wall_s(self, msg: mavlink.MAVLink_message) -> float:
        """Arrival time of a message on the wall clock the vehicle clock is predicted with:
        the transport's receive stamp when it has one (a backlog keeps its arrival
        times), else the daemon's wall clock."""
        rx_ns = getattr(msg, "_ftc_rx_ns", 0)
        return rx_ns * 1e-9 if rx_ns and self._rx_stamps else self.clock.monotonic()

    def _finite(self, *values: float) -> bool:
        """True if all are finite; otherwise the message is counted as malformed."""
        if all(map(math.isfinite, values)):
            return True
        self.vehicle.stats.malformed += 1
        return False

    def _on_position(self, msg: mavlink.MAVLink_local_position_ned_message) -> None:
        if not self._finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz):
            return
        sample = self.inputs.position(codec.position_sample(msg), self._wall_s(msg))
        if sample is not None:
            self.core.on_position(sample)

    def _on_esc_status(self, msg: mavlink.MAVLink_message) -> None:
        status = codec.decode_esc_status(msg)
        if status is None:
            self.vehicle.stats.malformed += 1
            return
        if not self.inputs.esc_half(status.t_s, status.index, status.rpm, self._wall_s(msg)):
            return
        sample = self._esc.add(status)
        if sample is not None and self.inputs.esc(sample):
            self.core.on_esc(sample)

    def _on_attitude(self, msg: mavlink.MAVLink_attitude_message) -> None:
        if not self._finite(msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed):
            return
        verdict, sample = self.inputs.attitude(codec.attitude_sample(msg), self._wall_s(msg))
        if verdict is None or verdict is ClockVerdict.QUARANTINED:
            return
        if verdict is ClockVerdict.STALE:
            # a repeat, a replay or a late one: stepping it would fly a made-up period (in
            # lockstep the extra command would advance the vehicle once more)
            self.stats.stale += 1
            return
        t_s = sample.t_s
        last = self._last_attitude_t
        self._last_attitude_wall = now_wall = self.clock.monotonic()
        if self._first_attitude_wall is None:
            self._first_attitude_wall = now_wall
        resumed = self.telemetry_lost or verdict is ClockVerdict.REBOOT
        if verdict is ClockVerdict.REBOOT:
            self._vehicle_rebooted(t_s, last)
            last = None
        if self.telemetry_lost:
            self._telemetry_restored(t_s)
            last = None
        period = self.options.control_period_s
        if last is not None and t_s - last > 1.5 * period:
            self.stats.missed_periods += int(round((t_s - last) / period)) - 1
        self._last_attitude_t = t_s
        out = self._step_core(sample, t_s, resumed)
        controls = out.controls if out is not None else self._safe_controls(t_s)
        packet = self.encoder.actuator_controls(t_s, controls)
        self.vehicle.send_nowait(packet)
        rx_ns = getattr(msg, "_ftc_rx_ns", 0)
        if rx_ns:
            self.stats.latency_ns.append(time.perf_counter_ns() - rx_ns)
        self.stats.periods += 1
        if self.tlog is not None:
            self.tlog.add(self.clock.time_usec(), packet)
        if out is not None:
            self.mode = out.mode
            if out.events:
                for event in out.events:
                    self.report(event)
            if self._residual_period is not None and t_s >= self._next_residual_t:
                self._next_residual_t = t_s + self._residual_period
                self._send_residuals(t_s, out.residuals)
        if self.tlog is not None:
            self.flush_tlog()
        stop_at = self.options.stop_at_s
        if stop_at is not None and t_s >= stop_at - 1e-9:
            self.request_stop(f"vehicle time reached {stop_at} s")

    def _step_core(self, sample: AttitudeSample, t_s: float, resumed: bool) -> Any:
        """One period of the core; None if it raised (reported as ``core_error``)."""
        core = self.core
        try:
            core.on_attitude(sample)
            if resumed:
                core.resume(t_s)
            out = core.step(t_s)
            controls = np.asarray(out.controls, dtype=float)
            if controls.shape != (8,) or not np.isfinite(controls).all():
                raise FloatingPointError(f"core command not finite: {controls.tolist()}")
            if controls.min() < 0.0 or controls.max() > 1.0:
                controls = np.clip(controls, 0.0, 1.0)
                out.controls = controls
        except Exception as err:  # nothing received may end the loop: report, fly safe
            self._core_error(t_s, err)
            return None
        self.safe.good(controls)
        return out

    def _safe_controls(self, t_s: float) -> np.ndarray:
        """The command of a failed period: motors off on the ground, else the last good
        command for a few periods, then the best-effort hover law of the failed set."""
        if self.mode in GROUND_MODES or self.mode is None:
            return np.zeros(8)
        try:
            failed = tuple(self.core.failed)
        except Exception:
            failed = ()
        return self.safe.command(failed)

    def _core_error(self, t_s: float, err: Exception) -> None:
        self.stats.core_errors += 1
        text = f"{type(err).__name__}: {err}"[:300]
        if not (self.stats.core_errors <= 10 or self.stats.core_errors % 200 == 0):
            return  # an error every period: report the first ones and then every 200th
        self._log(f"error in the control period at vehicle time {t_s:.3f} s ({text}); flying safe")
        try:
            failed = tuple(self.core.failed)
        except Exception:
            failed = ()
        self.report(Event(t_s, "core_error", failed=failed,
                          extra={"error": text, "count": self.stats.core_errors}))

    def _vehicle_rebooted(self, t_s: float, last: float | None) -> None:
        self.stats.vehicle_reboots += 1
        self._log(f"vehicle time base changed ({last} -> {t_s:.3f} s): vehicle reboot")
        self.report(Event(t_s, "vehicle_reboot", failed=tuple(self.core.failed),
                          extra={"previous_t_s": None if last is None else round(last, 6)}))

    # --------------------------------------------------------------- reports
    def send_both(self, packet: bytes) -> None:
        """Send one of the service's own packets to the vehicle and the GCS, and log it."""
        self.vehicle.send_nowait(packet)
        if self.gcs is not None:
            self.gcs.forward_to_gcs(packet)
        if self.tlog is not None:
            self.tlog.add(self.clock.time_usec(), packet)

    def report(self, event: Event) -> None:
        """Write an event to events.jsonl and announce it by STATUSTEXT."""
        if self.events is not None:
            try:
                self.events.write(event)
            except OSError as err:
                self._log_write_failed(err)
        if event.kind == "mixer_switched" and event.motor is None:
            new = set(event.failed) - set(self._announced_failed)
            if len(new) == 1:  # name the motor in the text, as DESIGN section 3 shows
                event = Event(event.t_s, event.kind, new.pop(), event.failed, event.source, event.extra)
            self._announced_failed = tuple(event.failed)
        text, severity = status_text(event, self.mode)
        self.send_both(self.encoder.statustext(text, severity))
        self.stats.statustexts += 1

    def flush_tlog(self) -> None:
        """Write the queued flight-log packets; a failed write is counted, never fatal."""
        try:
            self.tlog.flush()
        except OSError as err:
            self.tlog.discard()  # those packets are lost; do not retry them forever
            self._log_write_failed(err)

    def _log_write_failed(self, err: OSError) -> None:
        # flying on matters more than the logs: count it, say it once, end with exit code 1
        if not self.stats.log_write_errors:
            self._log(f"cannot write the logs ({err}); flying on without them")
        self.stats.log_write_errors += 1
        self.exit_code = 1

    def _send_residuals(self, t_s: float, residuals: np.ndarray) -> None:
        encode = self.encoder.named_value_float
        for name, value in zip(RESIDUAL_NAMES, residuals.tolist()):
            self.send_both(encode(t_s, name, value))

    def _system_status(self) -> int:
        if self.telemetry_lost or self.mode == "emergency":
            return mavlink.MAV_STATE_CRITICAL
        if self._last_attitude_t is None:
            return mavlink.MAV_STATE_STANDBY
        return mavlink.MAV_STATE_ACTIVE

    async def _heartbeat_loop(self) -> None:
        while True:
            self.send_both(self.encoder.heartbeat(self._system_status()))
            if self.tlog is not None:
                self.flush_tlog()
            await self.clock.sleep(self.options.heartbeat_period_s)

    # ------------------------------------------------------ telemetry watchdog
    async def _watchdog_loop(self) -> None:
        timeout = self.options.telemetry_timeout_s
        tick = min(timeout / 5.0, 0.1)
        while True:
            await self.clock.sleep(tick)
            last = self._last_attitude_wall
            if (last is not None and not self.telemetry_lost
                    and self.clock.monotonic() - last > timeout):
                self._telemetry_lost()

    def _vehicle_time(self) -> float:
        return self.vehicle_clock.now_s or 0.0

    def _telemetry_lost(self) -> None:
        self.telemetry_lost = True
        self.stats.telemetry_losses += 1
        t_s = self._vehicle_time()
        self._log(f"telemetry lost at vehicle time {t_s:.3f} s; waiting for it to return")
        self.report(Event(t_s, "telemetry_lost", failed=tuple(self.core.failed),
                          extra={"timeout_s": self.options.telemetry_timeout_s}))
        if self.tlog is not None:
            self.flush_tlog()

    def _telemetry_restored(self, t_s: float) -> None:
        self.telemetry_lost = False
        gap = t_s - (self._last_attitude_t if self._last_attitude_t is not None else t_s)
        self._last_attitude_t = None  # the gap is not a run of missed periods
        self._log(f"telemetry restored at vehicle time {t_s:.3f} s")
        self.report(Event(t_s, "telemetry_restored", failed=tuple(self.core.failed),
                          extra={"gap_s": round(gap, 6)}))

    # --------------------------------------------------------------- shutdown
    def _shutdown(self) -> None:
        reason = self.stop_reason or "stopped"
        try:
            if self.mode in GROUND_MODES and not self.telemetry_lost:
                packet = self.encoder.actuator_controls(self._vehicle_time(), np.zeros(8))
                self.vehicle.send_nowait(packet)
                if self.tlog is not None:
                    self.tlog.add(self.clock.time_usec(), packet)
            self.send_both(self.encoder.statustext(f"FTC: stopping ({reason})"[:50], "notice"))
        except Exception as err:  # a closed socket must not keep the logs open
            self._log(f"could not send the last messages: {err!r}")
        stats = self.summary()
        try:
            if self.events is not None:
                self.events.write(Event(self._vehicle_time(), "stopped", failed=tuple(self.core.failed),
                                        extra={"reason": reason, **stats}))
        except OSError as err:  # e.g. disk full: the flight log and the links still close
            self.exit_code = 1
            self._log(f"could not write the stopped event: {err}")
        finally:
            for close in (self.events and self.events.close, self.tlog and self.tlog.close,
                          self.vehicle.close, self.gcs and self.gcs.close):
                if close:
                    try:
                        close()
                    except OSError as err:
                        self.exit_code = 1
                        self._log(f"could not close a log or link: {err}")
        self._log(f"stopped ({reason}): {stats}")

    def summary(self) -> dict[str, Any]:
        """Counters of the run: periods, drops per link, latency (us)."""
        out: dict[str, Any] = {
            "periods": self.stats.periods, "missed_periods": self.stats.missed_periods,
            "telemetry_losses": self.stats.telemetry_losses,
            "vehicle_received": self.vehicle.stats.received,
            "vehicle_sent": self.vehicle.stats.sent,
            "vehicle_malformed": self.vehicle.stats.malformed,
            "vehicle_foreign": self.stats.foreign,
            "vehicle_stale": self.stats.stale,
            "input_drops": dict(self.inputs.drops),
            "core_errors": self.stats.core_errors,
            "vehicle_reboots": self.stats.vehicle_reboots,
            "vehicle_lockstep": self.vehicle_clock.lockstep,
            "vehicle_signed": getattr(self.vehicle, "signed", False),
            "vehicle_unsigned": self.vehicle.stats.unsigned,
            "vehicle_bad_signature": self.vehicle.stats.bad_signature,
            "vehicle_replayed": self.vehicle.stats.replayed,
            "vehicle_kernel_dropped": self.vehicle.stats.kernel_dropped,
            "log_write_errors": self.stats.log_write_errors,
            "vehicle_time_s": self.vehicle_clock.now_s,
            "flight_wall_s": (round(self._last_attitude_wall - self._first_attitude_wall, 4)
                              if self._first_attitude_wall is not None else None),
        }
        if self.gcs is not None:
            out.update(self.gcs.summary())
        out["scheduler"] = scheduler_name()
        out.update(self.stats.latency_us(self.options.control_period_s))
        return out
