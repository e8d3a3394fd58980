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
- the GCS link (:mod:`ftc_service.gcs.link`) relays between ground station and vehicle;
- ATTITUDE silent for ``telemetry_timeout_s`` of wall time (the vehicle's silence, or the
  daemon's own pause: ``cause``): ``telemetry_lost`` is reported and no commands are sent (flying blind is worse than the vehicle's own
  failsafe); the loop resumes with ``telemetry_restored`` when telemetry returns;
- under systemd (``Type=notify``, :mod:`ftc_service.runtime.sdnotify`): ``READY=1`` when the
  run starts (core built, links open), ``WATCHDOG=1`` from the control period (rate
  limited to a quarter of ``WatchdogSec``; while no control period runs, because the
  vehicle is silent, from a task of the same event loop, so a blocked loop stops both),
  ``STOPPING=1`` at shutdown;
- a stall of the loop itself (a telemetry datagram read later than the stall threshold
  after it arrived): the backlog is held, only the newest of each kind kept, the loop
  acts on the newest, the core re-baselines if the vehicle flew on meanwhile, and the
  stall is reported as ``loop_overrun`` (wall-clock ``stall_s``); a burst from a stalled
  vehicle and a gap in the ATTITUDE stamps re-baseline the core too;
- the flight state goes to ``state.json`` (:mod:`ftc_service.runtime.journal`, on a thread of its
  own); a restarted daemon resumes from it if it is recent and the vehicle flies
  (``resumed``), else starts fresh and says why (``fresh_start``);
- packets not from the vehicle's (system, component) (another system, or another
  component of the vehicle's system), malformed datagrams and telemetry with a NaN or infinite
  value (it would poison the observer and the controller for good) are counted and
  dropped; so is an ATTITUDE not newer than the last one (a repeat, a replay, a late one);
- every sample passes :class:`ftc_service.runtime.inputs.InputGate` first: the guarded control
  clock (only ATTITUDE moves it; a jump ahead is quarantined, a new time base adopted only
  after ``clock_reboot_samples`` agreeing samples: event ``vehicle_reboot``) and the
  physical ranges; drops are counted per reason (``input_drops``);
- an exception inside a control period is event ``core_error`` and a safe command
  (:class:`ftc_service.control.safety.SafeCommand`); nothing received ends the loop.

:meth:`Daemon.request_stop` (SIGINT/SIGTERM in ``ftc run``) ends it cleanly: motors off
if the vehicle is on the ground, a last STATUSTEXT, a ``stopped`` event with the link
counters and loop latency, logs closed.
"""

from __future__ import annotations

__all__ = ["Core", "Daemon", "DaemonOptions", "DaemonStats", "scheduler_name", "status_text"]

import asyncio
import math
import os
import sys
import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ftc_service.runtime import codec
from ftc_service.runtime.backlog import TELEMETRY_KINDS, Backlog
from ftc_service.runtime.clock import ClockVerdict, SystemClock, VehicleClock, WallClock
from ftc_service.errors import TransportClosed
from ftc_service.control.events import Event, EventLog
from ftc_link.dialect import decode_esc_telemetry
from ftc_link.geo import GeoOrigin
from ftc_service.gcs.link import GcsLink
from ftc_service.gcs.params import GcsFlightSettings
from ftc_service.gcs.pilot import VehicleState
from ftc_service.runtime.inputs import InputGate
from ftc_service.runtime.journal import JOURNAL_NAME, JournalRead, JournalWriter, read_journal
from ftc_service.control.safety import SafeCommand
from ftc_service.runtime.sdnotify import SdNotifier
from ftc_service.runtime.series import SeriesRecorder
from ftc_service.control.telemetry import AttitudeSample, EscSample, PositionSample  # noqa: F401
from ftc_service.runtime.tlog import TlogWriter
from ftc_link.transport import Transport

if TYPE_CHECKING:  # the core's parts, for the checker (the daemon is handed a built core)
    from ftc_service.control.controller import FlightController, FlightPlan
    from ftc_service.control.detectors.base import Detector

GROUND_MODES = frozenset({"ground", "landed"})
#: Consecutive vehicle HEARTBEATs with the other lockstep flag before the clock follows it.
LOCKSTEP_VOTES = 3
RESIDUAL_NAMES = tuple(f"FTC_R{i}" for i in range(1, 7))
# a telemetry message that waited longer than max(this, 4 control periods) to be read
# means the loop stalled (the kernel's receive stamp tells how long it waited)
STALL_MIN_S = 0.02
# a catch-up ends at an ATTITUDE at most one period old, or this long after the last
# held message (nothing more queued: in lockstep the vehicle waits for the command)
CATCHUP_QUIET_S = 0.002
# ATTITUDE stamps further apart than max(this, 4 periods): a telemetry gap, re-baseline
REALIGN_GAP_S = 0.05
# an ATTITUDE that arrived this much before the previous command left is part of a burst
# (less could be the error of its arrival stamp, read from two clocks)
BURST_MARGIN_NS = 200_000
#: PARAM_REQUEST_READ, PARAM_REQUEST_LIST, PARAM_SET: addressed to the daemon, answered by it
PARAM_MESSAGE_IDS = frozenset({mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
                               mavlink.MAVLINK_MSG_ID_PARAM_SET})
# a restart waits at most this long (vehicle s) for a position to tell whether it flies
RESUME_POSITION_WAIT_S = 0.25


class Core(Protocol):
    """What the daemon needs of :class:`ftc_service.control.core.FlightCore`."""

    airframe: Any
    table: Any
    detector: Detector
    plan: FlightPlan | None
    controller: FlightController

    @property
    def failed(self) -> tuple[int, ...]: ...
    @property
    def position(self) -> PositionSample | None: ...

    def on_attitude(self, sample: AttitudeSample) -> None: ...
    def on_position(self, sample: PositionSample) -> None: ...
    def on_esc(self, sample: EscSample) -> None: ...
    def step(self, t_s: float) -> Any: ...
    def resume(self, t_s: float) -> None: ...
    def rebaseline(self, t_s: float) -> None: ...
    def flight_key(self) -> tuple[Any, ...]: ...
    def flight_state(self) -> dict[str, Any]: ...
    def restore_flight(self, state: dict[str, Any], t_s: float) -> None: ...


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
    resume_window_s: float = 5.0
    control: str = "plan"
    gcs_identity: str = "autopilot"
    gcs_flight: GcsFlightSettings = field(default_factory=GcsFlightSettings)

    @classmethod
    def from_settings(cls, settings: Any) -> "DaemonOptions":
        """Pick the fields from a :class:`ftc_service.runtime.config.DaemonSettings`."""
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
                   gcs_profile=settings.gcs_profile, gcs_allow_inject=settings.gcs_allow_inject,
                   resume_window_s=settings.resume_window_s, control=settings.control,
                   gcs_identity=settings.gcs_identity, gcs_flight=settings.gcs_flight)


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
        The control core (:class:`ftc_service.control.core.FlightCore`), ready to step.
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
    notifier:
        The systemd notify sender (``SdNotifier.from_env()`` in ``ftc run``); none by default.
    """

    def __init__(self, core: Core, vehicle: Transport, options: DaemonOptions | None = None, *,
                 gcs: Transport | None = None, clock: WallClock | None = None,
                 log_dir: Path | None = None, log: Callable[[str], None] | None = None,
                 notifier: SdNotifier | None = None) -> None:
        self.core = core
        self.vehicle = vehicle
        self.options = opts = options or DaemonOptions()
        self.clock = clock or SystemClock()
        self.encoder = codec.Encoder(opts.system_id, opts.component_id,
                                     opts.vehicle_system_id, opts.vehicle_component_id)
        self.vehicle_clock = VehicleClock(opts.control_period_s, opts.clock_jump_tolerance_s,
                                          opts.clock_reboot_samples)
        self.inputs = InputGate(core.airframe, self.vehicle_clock)
        # the core's prebuilt laws hold the hover commands already (start-up time)
        self.safe = SafeCommand(core.airframe, core.table, laws=getattr(core, "laws", None))
        self._lockstep_votes = 0
        # the transports' receive stamps are host time: use them with the host's clock only
        self._rx_stamps = isinstance(self.clock, SystemClock)
        self.stats = DaemonStats()
        self.notifier = notifier or SdNotifier(None)
        self.exit_code = 0
        self.stop_reason: str | None = None
        self.mode: str | None = None
        self.telemetry_lost = False
        # why the real-time priority asked for was not granted (None: granted or not asked)
        self.scheduler_note: str | None = None
        self._log = log or (lambda line: print(f"ftc run: {line}", file=sys.stderr, flush=True))
        self.events: EventLog | None = None
        self.tlog: TlogWriter | None = None
        if log_dir is not None:
            self.events = EventLog(Path(log_dir) / "events.jsonl")
            self.tlog = TlogWriter(Path(log_dir) / "flight.tlog")
        # the report's time series (residuals, modes, commands): ftc_service.runtime.series
        self.series = SeriesRecorder.for_core(log_dir, core) if log_dir is not None else None
        self.gcs_server: Any = None  # ftc_service.gcs.server.GcsServer on a GCS link
        self.gcs = GcsLink(gcs, self) if gcs is not None else None
        if self.gcs is not None:
            from ftc_service.gcs.setup import build_gcs_server, guidance_of
            build_gcs_server(self, guidance_of(core, opts.control))
        from ftc_service.gcs.setup import build_vehicle_params
        self._vehicle_params = build_vehicle_params(self)  # the daemon's parameters as 1/191 there
        self._esc_status_seen = False
        self._esc = codec.EscAssembler()
        self._last_attitude_wall: float | None = None
        self._first_attitude_wall: float | None = None
        self._last_attitude_t: float | None = None
        self._next_residual_t = 0.0
        self._residual_period = 1.0 / opts.residual_report_hz if opts.residual_report_hz > 0 else None
        self._stop = asyncio.Event()
        self._vehicle_seen = False
        self._announced_failed: tuple[int, ...] = ()
        period_ns = round(opts.control_period_s * 1e9)
        self._period_ns = period_ns
        self._stall_ns = max(round(STALL_MIN_S * 1e9), 4 * period_ns)
        self._backlog = Backlog()
        self._last_active_ns = 0
        self._realign = False
        self._sent_ns = 0       # perf_counter_ns when the last command left
        self._prev_rx_ns = 0    # arrival of the last ATTITUDE stepped
        self._early = 0         # consecutive ATTITUDEs that arrived before the last command left
        self._lost_cause = "vehicle_silent"
        self._lost_gap_s = 0.0
        self._journal: JournalWriter | None = None
        self._journal_key: tuple | None = None
        self._journal_next = 0.0
        self._start: JournalRead | None = None   # the start-up decision still to take
        self._start_t: float | None = None
        if log_dir is not None:
            self._open_journal(Path(log_dir) / JOURNAL_NAME)
        self._handlers: dict[str, Callable[[Any], None]] = {
            "ATTITUDE": self._on_attitude,
            "LOCAL_POSITION_NED": self._on_position,
            "ESC_STATUS": self._on_esc_status,
            f"UNKNOWN_{codec.MSG_ID_ESC_STATUS}": self._on_esc_status,
            "HEARTBEAT": self._on_heartbeat,
            "GPS_GLOBAL_ORIGIN": self._on_gps_origin,
            "UNKNOWN_11030": self._on_esc_telemetry,
            "UNKNOWN_11031": self._on_esc_telemetry,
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
            tasks.append(asyncio.create_task(self._gcs_tick_loop(), name="gcs-telemetry"))
        if self.notifier.watchdog_enabled:
            tasks.append(asyncio.create_task(self._idle_ping_loop(), name="sd-watchdog"))
        for task in tasks:
            task.add_done_callback(self._task_done)
        self.notifier.ready("commanding the vehicle on each ATTITUDE")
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
        msg_id, system, component = codec.header_ids(buf)
        if msg_id in PARAM_MESSAGE_IDS and self._for_service(msg):
            try:  # the daemon's own parameters, asked for through the vehicle (any system)
                self._vehicle_params.handle(msg)
            except Exception:  # nothing received may end the loop
                self.vehicle.stats.malformed += 1
            return
        opts = self.options
        if system != opts.vehicle_system_id or component != opts.vehicle_component_id:
            self.stats.foreign += 1
            return
        if self.gcs is not None:
            self.gcs.relay_vehicle(buf)
        kind = msg.get_type()
        handler = self._handlers.get(kind)
        if handler is None:
            return
        now_ns = time.perf_counter_ns()
        try:
            held = kind in TELEMETRY_KINDS and self._catching_up(kind, msg, now_ns)
            self._last_active_ns = now_ns
            if not held:
                handler(msg)
        except Exception as err:  # nothing received may end the loop
            self._core_error(self._vehicle_time(), err)

    def _for_service(self, msg: mavlink.MAVLink_message) -> bool:
        opts = self.options
        return (getattr(msg, "target_system", -1) == opts.system_id
                and getattr(msg, "target_component", -1) == opts.component_id)

    # ------------------------------------------------- stalls of the loop itself
    def _catching_up(self, kind: str, msg: mavlink.MAVLink_message, now_ns: int) -> bool:
        """True if ``msg`` is held back: the loop stalled and is reading what queued meanwhile.

        The kernel's receive stamp (``msg._ftc_rx_ns``) tells how long a message waited;
        longer than the stall threshold means the loop did not run. Telemetry is then
        held (newest of each kind) until an ATTITUDE at most one period old arrives or
        nothing more comes for ``CATCHUP_QUIET_S``; then the loop acts on the newest.
        """
        rx_ns = getattr(msg, "_ftc_rx_ns", 0) or now_ns
        age_ns = now_ns - rx_ns
        backlog = self._backlog
        if not backlog.active:
            if age_ns <= self._stall_ns:
                return False
            if rx_ns < backlog.released_ns:  # still old, left over from the stall just handled
                backlog.start(now_ns, 0.0, report=False)
            else:
                since_ns = now_ns - self._last_active_ns if self._last_active_ns else age_ns
                backlog.start(now_ns, min(since_ns, age_ns + self._period_ns) / 1e9)
            asyncio.get_running_loop().call_later(CATCHUP_QUIET_S, self._catchup_quiet)
        if kind == "ATTITUDE" and age_ns <= self._period_ns:
            self._end_catch_up(now_ns, fresh=True)
            return False
        backlog.hold(kind, msg, now_ns)
        return True

    def _catchup_quiet(self) -> None:
        backlog = self._backlog
        if not backlog.active or self._stop.is_set():
            return
        now_ns = time.perf_counter_ns()
        wait_ns = backlog.last_hold_ns + round(CATCHUP_QUIET_S * 1e9) - now_ns
        if wait_ns > 0:
            asyncio.get_running_loop().call_later(wait_ns / 1e9, self._catchup_quiet)
            return
        try:
            self._end_catch_up(now_ns, fresh=False)
        except Exception as err:  # nothing received may end the loop (as in on_vehicle_message)
            self._core_error(self._vehicle_time(), err)

    def _end_catch_up(self, now_ns: int, fresh: bool) -> None:
        """Report the stall, hand the newest held samples on, and re-baseline the core
        if the vehicle flew on meanwhile (more than one of its periods went unanswered)."""
        backlog = self._backlog
        report = backlog.report
        stall_s = backlog.stall_s
        held = backlog.take(now_ns)
        periods = backlog.attitudes + (1 if fresh else 0)
        dropped = backlog.dropped + (1 if fresh and backlog.attitudes else 0)
        self.stats.backlog_dropped += dropped
        if periods >= 2:
            self._realign = True
        if report:
            att = [m for k, m in held if k == "ATTITUDE"]
            t_s = att[-1].time_boot_ms / 1e3 if att else self._vehicle_time()
            self.stats.loop_overruns += 1
            self.stats.longest_stall_s = max(self.stats.longest_stall_s, stall_s)
            self._log(f"loop stalled for {stall_s:.3f} s (wall); {periods} vehicle periods queued, "
                      "acting on the newest")
            self.report(Event(t_s, "loop_overrun", failed=tuple(self.core.failed),
                              extra={"stall_s": round(stall_s, 4), "cause": "daemon_paused",
                                     "periods_queued": periods, "backlog_dropped": dropped}))
            if stall_s > self.options.telemetry_timeout_s and not self.telemetry_lost:
                self._telemetry_lost("daemon_paused", stall_s, t_s)
        for kind, m in held:
            if kind == "ATTITUDE" and fresh:
                continue  # the fresh one that ended the catch-up is newer
            self._handlers[kind](m)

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
        self._esc_status_seen = True
        self._take_esc(status, msg)

    def _on_esc_telemetry(self, msg: mavlink.MAVLink_message) -> None:
        """ArduPilot's ESC_TELEMETRY_1_TO_4 / 5_TO_8: rpm for the ESC channel when the
        vehicle sends no ESC_STATUS (which carries its own time stamp). It carries no time:
        it is stamped with the vehicle time of the last ATTITUDE."""
        if self._esc_status_seen:
            return
        tel = decode_esc_telemetry(msg)
        if tel is None:
            self.vehicle.stats.malformed += 1
            return
        t_s = self.vehicle_clock.now_s
        if t_s is None:
            return
        self._take_esc(codec.EscStatus(t_s, tel.index, tel.rpm, tel.src_system, tel.src_component,
                                       tel.current_a), msg)

    def _on_gps_origin(self, msg: mavlink.MAVLink_gps_global_origin_message) -> None:
        """The vehicle's GPS origin anchors the ground station's global targets."""
        if self.gcs_server is None:
            return
        try:
            origin = GeoOrigin(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        except ValueError:
            self.vehicle.stats.malformed += 1
            return
        self.gcs_server.pilot.origin = origin

    def _take_esc(self, status: codec.EscStatus, msg: mavlink.MAVLink_message) -> None:
        if not self.inputs.esc_half(status.t_s, status.index, status.rpm, self._wall_s(msg), status.current_a):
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
        prev_wall = self._last_attitude_wall
        self._last_attitude_wall = now_wall = self.clock.monotonic()
        if self._first_attitude_wall is None:
            self._first_attitude_wall = now_wall
        resumed = self.telemetry_lost or verdict is ClockVerdict.REBOOT
        if verdict is ClockVerdict.REBOOT:
            self._vehicle_rebooted(t_s, last)
            last = None
        if self.telemetry_lost:
            self._telemetry_restored(t_s, now_wall - prev_wall if prev_wall is not None else None)
            last = None
        period = self.options.control_period_s
        if last is not None and t_s - last > 1.5 * period:
            self.stats.missed_periods += int(round((t_s - last) / period)) - 1
        self._last_attitude_t = t_s
        if self._start is not None:
            self.core.on_attitude(sample)
            if not self._decide_start(t_s):
                self.notifier.watchdog(now_wall)  # alive: waiting to know whether the vehicle flies
                return  # a restart: no command before it knows whether the vehicle flies
        rx_ns = getattr(msg, "_ftc_rx_ns", 0)
        out = self._step_core(sample, t_s, resumed, last, rx_ns)
        controls = out.controls if out is not None else self._safe_controls(t_s)
        if self.gcs_server is not None and self.gcs_server.pilot.killed:
            controls = np.zeros(8)  # a ground station's forced disarm in flight
        packet = self.encoder.actuator_controls(t_s, controls)
        self._sent_ns = time.perf_counter_ns()  # before the send: no answer to it can arrive earlier
        self.vehicle.send_nowait(packet)
        self.notifier.watchdog(now_wall)
        if rx_ns:
            self.stats.latency_ns.append(time.perf_counter_ns() - rx_ns)
        self.stats.periods += 1
        if self.tlog is not None:
            self.tlog.add(self.clock.time_usec(), packet)
        if out is not None:
            if out.parachute_release:   # the motors are cut already (controls above)
                self._release_parachute()
            self.mode = out.mode
            if self.series is not None:
                self.series.record(out)
            if self.gcs_server is not None:
                self._gcs_period(t_s, out.mode)
            if out.events:
                for event in out.events:
                    self.report(event)
            if self._residual_period is not None and t_s >= self._next_residual_t:
                self._next_residual_t = t_s + self._residual_period
                self._send_residuals(t_s, out.residuals)
        if self.tlog is not None:
            self.flush_tlog()
        if self._journal is not None:
            self._journal_offer(t_s, now_wall)
        stop_at = self.options.stop_at_s
        if stop_at is not None and t_s >= stop_at - 1e-9:
            self.request_stop(f"vehicle time reached {stop_at} s")

    def _gcs_period(self, t_s: float, core_mode: str) -> None:
        """Hand the ground-station pilot this period's state (positions, flying, landed)."""
        core = self.core
        pos = getattr(core, "position", None)
        ctrl = getattr(core, "controller", None)
        p = pos.pos_ned_m if pos is not None else None
        pilot = self.gcs_server.pilot
        flying = bool(getattr(ctrl, "motors_on", False))
        if self.options.control == "plan":
            origin = getattr(ctrl, "origin_ned_m", None)
            if origin is not None:
                pilot.home_ned_m = tuple(origin)
            pilot.state = VehicleState(t_s, None if p is None else (float(p[0]), float(p[1]), float(p[2])),
                                       flying, getattr(ctrl, "phase", "") == "landed", core_mode)
            return
        pilot.update(VehicleState(t_s, None if p is None else (float(p[0]), float(p[1]), float(p[2])),
                                  flying, getattr(ctrl, "phase", "") == "landed", core_mode))

    def _release_parachute(self) -> None:
        """MAV_CMD_DO_PARACHUTE release to the vehicle, sent three times (a lost datagram must not lose it)."""
        for k in range(3):
            self.vehicle.send_nowait(self.encoder.parachute_release(confirmation=k))
        self.send_both(self.encoder.statustext("FTC: parachute release commanded", "critical"))
        if self.gcs_server is not None:
            self.gcs_server.pilot.parachute()
            self.gcs_server.statustext("FTC: parachute release commanded", "critical")

    def _step_core(self, sample: AttitudeSample, t_s: float, resumed: bool, last: float | None,
                   rx_ns: int) -> Any:
        """One period of the core; None if it raised (reported as ``core_error``)."""
        core = self.core
        try:
            core.on_attitude(sample)
            self._align(t_s, last, resumed, rx_ns)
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

    def _align(self, t_s: float, last: float | None, resumed: bool, rx_ns: int) -> None:
        """Before the step: after a gap the core's detectors re-baseline instead of judging it.

        Gaps: a stall of the loop whose backlog was dropped (``_realign``), ATTITUDE stamps
        further apart than the realign gap, and a burst from the vehicle: the second of
        consecutive ATTITUDEs that each arrived before the command for the previous one
        was sent (by more than ``BURST_MARGIN_S``: the arrival stamp's own error), while
        arrivals came faster than half the vehicle's own rate (the vehicle stalled, then
        sent the periods it flew on the old command at once; a lockstep vehicle waits for
        each command). The first frames of a burst are as good as an ordinary late
        period: the vehicle held the command the core assumes. The step after a burst
        re-baselines too: the burst's commands reached the vehicle all at once.
        """
        prev_rx_ns, self._prev_rx_ns = self._prev_rx_ns, rx_ns
        early = (rx_ns != 0 and rx_ns < self._sent_ns - BURST_MARGIN_NS and last is not None
                 and prev_rx_ns != 0 and rx_ns - prev_rx_ns < 0.5e9 * (t_s - last))
        self._early = self._early + 1 if early else 0
        burst = self._early >= 2
        core = self.core
        if resumed:
            core.resume(t_s)
            self._realign = False
        elif burst or self._realign or (last is not None and t_s - last > self._realign_gap_s):
            core.rebaseline(t_s)
            self._realign = bool(burst)
            self.stats.realigned += 1

    @property
    def _realign_gap_s(self) -> float:
        return max(REALIGN_GAP_S, 4 * self.options.control_period_s)

    # ------------------------------------------------ the journal and a restart
    def _open_journal(self, path: Path) -> None:
        """Read the journal a killed daemon left (the start-up decision waits for telemetry)
        and start the writer thread; nothing is written before that decision."""
        window = self.options.resume_window_s
        airframe = getattr(getattr(self.core, "airframe", None), "name", None)
        if airframe is None:
            return  # a core without flight state (tests): no journal
        if window > 0:
            self._start = read_journal(path, airframe, window, self.clock.time_usec() / 1e6)
        else:
            self._start = JournalRead(None, "resume_window_s is 0")
        self._journal = JournalWriter(path)

    def _decide_start(self, t_s: float) -> bool:
        """Resume from the journal or start fresh; False while waiting for a position."""
        read = self._start
        assert read is not None
        core = self.core
        state = read.state
        reason = read.reason
        if state is not None:
            pos = core.position
            if pos is None:
                if self._start_t is None:
                    self._start_t = t_s
                if t_s - self._start_t < RESUME_POSITION_WAIT_S:
                    return False
                reason = "no position telemetry to tell whether the vehicle flies"
            else:
                reason = self._resume_refusal(state, t_s, pos.pos_ned_m)
        self._start = None
        if reason is None and state is not None:  # a usable journal (JournalRead.reason None)
            try:
                core.restore_flight(state, t_s)
            except Exception as err:  # a journal that passed the checks but cannot be flown
                reason = f"journal could not be applied ({err!r})"
        if reason is None and state is not None:
            self._announced_failed = tuple(core.failed)
            self.mode = state["mode"]
            self._log(f"resumed from the journal ({read.age_s:.2f} s old): failed {list(core.failed)}, "
                      f"phase {state['phase']}")
            self.report(Event(t_s, "resumed", failed=tuple(core.failed),
                              extra={"phase": state["phase"], "mode": state["mode"],
                                     "control_mode": state["control_mode"],
                                     "detector": getattr(getattr(core, "detector", None), "name", None),
                                     "journal_age_s": round(read.age_s or 0.0, 3),
                                     "journal_vehicle_time_s": state["vehicle_time_s"]}))
        else:
            self._log(f"fresh start: {reason}")
            detector = getattr(getattr(core, "detector", None), "name", None)
            self.report(Event(t_s, "fresh_start", failed=tuple(core.failed),
                              extra={"reason": reason, "detector": detector}))
        return True

    def _resume_refusal(self, state: dict, t_s: float, pos_ned_m) -> str | None:
        """Why the journal cannot be resumed with the vehicle at ``pos_ned_m``, or None."""
        core = self.core
        if t_s + 1.0 < state["vehicle_time_s"]:
            return f"vehicle time {t_s:.2f} s is before the journal's {state['vehicle_time_s']:.2f} s (vehicle restarted)"
        if state["phase"] not in ("takeoff", "hover", "landing") or state["origin_ned_m"] is None:
            return f"journal phase {state['phase']}: the vehicle was not flying"
        if state["plan"] != (core.plan.model_dump(mode="json") if core.plan is not None else None):
            return "the flight plan differs from the journal's"
        height = state["origin_ned_m"][2] - float(pos_ned_m[2])
        if height < core.controller.config.touchdown_altitude_m:
            return f"telemetry shows the vehicle on the ground ({height:.2f} m above the take-off point)"
        return None

    def _journal_offer(self, t_s: float, now_wall: float) -> None:
        """Hand the writer thread a snapshot on a change of flight state, and at 1 Hz."""
        core, journal = self.core, self._journal
        if journal is None:
            return
        key = core.flight_key()
        if key != self._journal_key or now_wall >= self._journal_next:
            self._journal_key = key
            self._journal_next = now_wall + 1.0
            journal.offer({**core.flight_state(), "vehicle_time_s": t_s,
                                 "wall_time_s": self.clock.time_usec() / 1e6})

    # --------------------------------------------------------------- reports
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
                self._log_write_failed(err)
        if event.kind == "mixer_switched" and event.motor is None:
            new = set(event.failed) - set(self._announced_failed)
            if len(new) == 1:  # name the motor in the text, as docs/daemon.md ("Reports") shows
                event = Event(event.t_s, event.kind, new.pop(), event.failed, event.source, event.extra)
            self._announced_failed = tuple(event.failed)
        text, severity = status_text(event, self.mode)
        for packet in self.encoder.statustexts(text, severity):
            self.send_both(packet)
        if self.gcs_server is not None:
            self.gcs_server.statustext(text, severity)
        self.stats.statustexts += 1

    def flush_tlog(self) -> None:
        """Write the queued flight-log packets; a failed write is counted, never fatal."""
        tlog = self.tlog
        if tlog is None:
            return
        try:
            tlog.flush()
        except OSError as err:
            tlog.discard()  # those packets are lost; do not retry them forever
            self._log_write_failed(err)

    def _log_write_failed(self, err: OSError) -> None:
        # flying on matters more than the logs: count it, say it once, end with exit code 1
        if not self.stats.log_write_errors:
            self._log(f"cannot write the logs ({err}); flying on without them")
        self.stats.log_write_errors += 1
        self.exit_code = 1

    def _send_residuals(self, t_s: float, residuals: np.ndarray) -> None:
        encode = self.encoder.named_value_float
        server = self.gcs_server
        for name, value in zip(RESIDUAL_NAMES, residuals.tolist()):
            self.send_both(encode(t_s, name, value))
            if server is not None:
                server.send(mavlink.MAVLink_named_value_float_message(
                    int(t_s * 1000.0 + 0.5), name.encode("ascii"), float(value)))

    def system_status(self) -> int:
        """MAV_STATE of HEARTBEAT: critical in an emergency or without telemetry."""
        return self._system_status()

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

    async def _gcs_tick_loop(self) -> None:
        """The GCS server's periodic telemetry (HEARTBEAT, landed state, home, mission), 10 Hz wall."""
        server = self.gcs_server
        while True:
            try:
                server.tick(self.clock.monotonic())
            except Exception as err:  # a report that cannot be built must not end the link
                self._log(f"GCS telemetry error: {err!r}")
            if self.tlog is not None:
                self.flush_tlog()
            await self.clock.sleep(0.1)

    async def _idle_ping_loop(self) -> None:
        """systemd watchdog pings while no control period runs (vehicle silent or not yet
        heard): the control period pings otherwise. A task of the same event loop, so a
        loop that blocks stops these pings too."""
        watchdog_s = self.notifier.watchdog_s
        assert watchdog_s is not None  # the task runs only with the watchdog enabled
        interval = watchdog_s / 4.0
        while True:
            await self.clock.sleep(interval)
            now = self.clock.monotonic()
            last = self._last_attitude_wall
            if last is None or now - last > interval:
                self.notifier.watchdog(now)

    # ------------------------------------------------------ telemetry watchdog
    async def _watchdog_loop(self) -> None:
        """Telemetry loss in wall time. A tick that comes late by more than a tick means
        the daemon itself did not run: the vehicle loop first reads what queued meanwhile
        (its stall is a ``loop_overrun``), and the next tick judges the vehicle."""
        timeout = self.options.telemetry_timeout_s
        tick = min(timeout / 5.0, 0.1)
        late_limit = max(tick, self._stall_ns / 1e9)
        clock = self.clock
        due = clock.monotonic() + tick
        while True:
            await clock.sleep(max(0.0, due - clock.monotonic()))
            now = clock.monotonic()
            late = now - due
            if timeout != self.options.telemetry_timeout_s:  # set in flight (parameter FTC_TEL_TMO)
                timeout = self.options.telemetry_timeout_s
                tick = min(timeout / 5.0, 0.1)
                late_limit = max(tick, self._stall_ns / 1e9)
            due = now + tick
            if late > late_limit:
                continue
            last = self._last_attitude_wall
            if last is not None and not self.telemetry_lost and now - last > timeout:
                self._telemetry_lost("vehicle_silent", now - last)

    def _vehicle_time(self) -> float:
        return self.vehicle_clock.now_s or 0.0

    def _telemetry_lost(self, cause: str, gap_s: float, t_s: float | None = None) -> None:
        """No control for longer than ``telemetry_timeout_s`` of wall time: ``cause`` is
        ``vehicle_silent`` (no ATTITUDE came) or ``daemon_paused`` (the daemon did not run)."""
        self.telemetry_lost = True
        self._lost_cause = cause
        self._lost_gap_s = gap_s
        self.stats.telemetry_losses += 1
        t_s = self._vehicle_time() if t_s is None else t_s
        self._log(f"telemetry lost at vehicle time {t_s:.3f} s ({cause}, {gap_s:.3f} s); "
                  "waiting for it to return")
        self.report(Event(t_s, "telemetry_lost", failed=tuple(self.core.failed),
                          extra={"timeout_s": self.options.telemetry_timeout_s, "cause": cause,
                                 "silent_s": round(gap_s, 4)}))
        if self.tlog is not None:
            self.flush_tlog()

    def _telemetry_restored(self, t_s: float, wall_gap_s: float | None) -> None:
        self.telemetry_lost = False
        gap = t_s - (self._last_attitude_t if self._last_attitude_t is not None else t_s)
        self._last_attitude_t = None  # the gap is not a run of missed periods
        self._log(f"telemetry restored at vehicle time {t_s:.3f} s")
        self.report(Event(t_s, "telemetry_restored", failed=tuple(self.core.failed),
                          extra={"gap_s": round(max(wall_gap_s if wall_gap_s is not None else gap,
                                                    self._lost_gap_s), 4),
                                 "vehicle_gap_s": round(gap, 6), "cause": self._lost_cause}))

    # --------------------------------------------------------------- shutdown
    def _shutdown(self) -> None:
        reason = self.stop_reason or "stopped"
        self.notifier.stopping(reason)
        try:
            if self.mode in GROUND_MODES and not self.telemetry_lost:
                packet = self.encoder.actuator_controls(self._vehicle_time(), np.zeros(8))
                self.vehicle.send_nowait(packet)
                if self.tlog is not None:
                    self.tlog.add(self.clock.time_usec(), packet)
            self.send_both(self.encoder.statustext(f"FTC: stopping ({reason})"[:50], "notice"))
            if self.gcs_server is not None:
                self.gcs_server.statustext(f"FTC: stopping ({reason})", "notice")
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
            for close in (self._journal and self._journal.close,
                          self.events and self.events.close, self.tlog and self.tlog.close,
                          self.series and self.series.close,
                          self.vehicle.close, self.gcs and self.gcs.close):
                if close:
                    try:
                        close()
                    except OSError as err:
                        self.exit_code = 1
                        self._log(f"could not close a log or link: {err}")
        self.notifier.close()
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
            "detector": getattr(getattr(self.core, "detector", None), "name", None),
            "core_errors": self.stats.core_errors,
            "vehicle_reboots": self.stats.vehicle_reboots,
            "vehicle_lockstep": self.vehicle_clock.lockstep,
            "vehicle_signed": getattr(self.vehicle, "signed", False),
            "vehicle_unsigned": self.vehicle.stats.unsigned,
            "vehicle_bad_signature": self.vehicle.stats.bad_signature,
            "vehicle_replayed": self.vehicle.stats.replayed,
            "vehicle_kernel_dropped": self.vehicle.stats.kernel_dropped,
            "log_write_errors": self.stats.log_write_errors,
            "loop_overruns": self.stats.loop_overruns,
            "longest_stall_s": round(self.stats.longest_stall_s, 4),
            "backlog_dropped": self.stats.backlog_dropped,
            "realigned": self.stats.realigned,
            "journal_writes": self._journal.writes if self._journal is not None else 0,
            "journal_errors": self._journal.errors if self._journal is not None else 0,
            "vehicle_time_s": self.vehicle_clock.now_s,
            "flight_wall_s": (round(self._last_attitude_wall - self._first_attitude_wall, 4)
                              if self._first_attitude_wall is not None and self._last_attitude_wall is not None
                              else None),
        }
        if self.gcs is not None:
            out.update(self.gcs.summary())
        out["scheduler"] = scheduler_name()
        if self.scheduler_note:
            out["scheduler_note"] = self.scheduler_note
        out.update(self.stats.latency_us(self.options.control_period_s))
        return out
