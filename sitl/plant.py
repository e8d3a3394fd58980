"""The simulated vehicle: physics, motors, faults, ground contact, crash detection, sensors.

:class:`Plant` is the in-process API (``ftc simulate`` drives it directly; the MAVLink
endpoint of ``ftc sitl`` wraps it). Commands go in with :meth:`Plant.set_command`,
time moves with :meth:`Plant.advance`, and the only way out for a controller is
:meth:`Plant.sense` (noisy sensors). :attr:`Plant.truth` is for logs and tests.
"""

from __future__ import annotations

__all__ = ["Plant", "PlantConfig", "SensorFrame", "StateRecorder", "TrueState"]

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike
from pydantic import BaseModel, ConfigDict, Field

from mixers.airframe import Airframe, load_airframe
from mixers.effectiveness import moment_signs
from sitl import physics as ph
from sitl import sensors as sn
from sitl.errors import PlantError

FAULT_KINDS = ("ok", "off", "stuck", "partial", "prop_loss")
NonNeg = Annotated[float, Field(ge=0)]
Positive = Annotated[float, Field(gt=0)]


class StateRecorder(Protocol):
    """Where :meth:`Plant.lockstep` records the true state (``sitl.truth.StateCsvWriter``):
    asked once per period, it keeps a row when one is due."""

    def sample(self, plant: Plant) -> None: ...

    def due(self, t_s: float) -> bool: ...

    def undo_due(self) -> None: ...

    def take(self, row: list[float]) -> None: ...


class PlantConfig(BaseModel):
    """Plant settings; every default is documented in docs/sitl.md.

    Noise levels are one standard deviation of white Gaussian noise added to each sample.
    The gyro level is chosen so that a fault-free hover gives rate residuals with a
    maximum near 0.12 rad/s, as the paper reports (section IV.B.1).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    integration_step_s: Annotated[float, Field(gt=0, le=0.01)] = 0.001
    noise: bool = True
    gyro_noise_rad_s: NonNeg = 0.028
    attitude_noise_rad: NonNeg = 0.002
    position_noise_m: NonNeg = 0.003
    velocity_noise_m_s: NonNeg = 0.01
    accel_noise_m_s2: NonNeg = 0.05
    baro_noise_m: NonNeg = 0.05
    rpm_noise_rpm: NonNeg = 10.0
    current_noise_a: NonNeg = 0.05
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gusts: bool = False
    gust_std_m_s: NonNeg = 0.5
    gust_time_constant_s: Positive = 2.0
    gust_update_s: Positive = 0.01
    crash_speed_m_s: Positive = 2.0
    crash_tilt_deg: Annotated[float, Field(gt=0, le=180)] = 60.0
    coaxial_stop_fraction: Annotated[float, Field(ge=0, lt=1)] = 0.1
    reaction_torque: bool = True
    gyro_sign: Literal[1, -1] = -1
    off_mode: Literal["brake", "freewheel"] = "brake"
    battery_voltage_v: Positive = 15.2
    motor_torque_constant_nm_a: Positive = 0.02
    parachute: bool = False
    parachute_drag_area_m2: Positive = 1.6
    parachute_air_density_kg_m3: Positive = 1.225
    parachute_delay_s: NonNeg = 0.5
    parachute_inflation_s: NonNeg = 0.5
    parachute_min_altitude_m: NonNeg = 10.0
    parachute_landing_speed_m_s: Positive = 5.0
    parachute_arm_m: NonNeg = 0.5


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """What the vehicle's sensors report at ``t_s`` (noise included; SI units, NED/FRD)."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    accel_body_m_s2: np.ndarray
    gyro_rad_s: np.ndarray
    rpm: np.ndarray
    current_a: np.ndarray
    voltage_v: float
    pressure_alt_m: float


@dataclass(frozen=True, slots=True)
class TrueState:
    """The true state of the plant (for logs and tests, never for telemetry)."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    euler_rad: np.ndarray
    rates_rad_s: np.ndarray
    quat_wxyz: np.ndarray
    omega_rad_s: np.ndarray
    thrust_n: np.ndarray
    on_ground: bool


#: SensorFrame's slot setters in field order (what its frozen __init__ does through object.__setattr__,
#: at half the cost: a frame is built every control period)
_FRAME_SLOTS = tuple(SensorFrame.__dict__[name].__set__ for name in SensorFrame.__dataclass_fields__)


class Plant:
    """A coaxial octorotor resting on the ground at t = 0.

    Parameters
    ----------
    airframe
        An :class:`~mixers.airframe.Airframe`, or a shipped name / path.
    config
        Plant settings (:class:`PlantConfig`); defaults if ``None``.
    seed
        Seed of the sensor-noise and gust generators (independent streams).
    """

    def __init__(self, airframe: Airframe | str, config: PlantConfig | None = None, seed: int = 1) -> None:
        self.airframe = airframe if isinstance(airframe, Airframe) else load_airframe(airframe)
        self.config = config or PlantConfig()
        self.seed = int(seed)
        af, cfg = self.airframe, self.config
        noise_seq, gust_seq = np.random.SeedSequence(self.seed).spawn(2)
        self._noise_rng = np.random.default_rng(noise_seq)
        self._gust_rng = np.random.default_rng(gust_seq)

        # the plant's arrays are slices of one block, laid out as sensors.lockstep_readings reads it
        self._mem = mem = np.zeros(sn.M_SIZE)
        prm = mem[sn.M_PRM:sn.M_PRM + ph.N_PARAMS]
        prm[ph.P_MASS] = af.body.mass_kg
        prm[ph.P_G] = af.body.gravity_m_s2
        prm[ph.P_IXX:ph.P_IZZ + 1] = af.body.inertia_kg_m2
        prm[ph.P_JR] = af.rotor.inertia_kg_m2
        prm[ph.P_KFS] = af.thrust_coefficient
        prm[ph.P_KT] = af.rotor.kt_nm_s2
        prm[ph.P_TAU] = af.rotor.time_constant_s
        prm[ph.P_WMAX] = af.max_speed_rad_s
        prm[ph.P_EFF_BOTH] = af.coaxial.efficiency_both
        prm[ph.P_EFF_SINGLE] = af.coaxial.efficiency_single
        prm[ph.P_W_STOP] = cfg.coaxial_stop_fraction * af.hover_speed_rad_s
        prm[ph.P_DLX:ph.P_DLZ + 1] = af.body.drag_linear_n_s_m
        prm[ph.P_DAX:ph.P_DAZ + 1] = af.body.drag_angular_nm_s_rad
        prm[ph.P_REACTION] = 1.0 if cfg.reaction_torque else 0.0
        prm[ph.P_GYRO_SIGN] = float(cfg.gyro_sign)
        prm[ph.P_CHUTE_ARM] = cfg.parachute_arm_m
        self._prm = prm
        self._chute_k_full = 0.5 * cfg.parachute_air_density_kg_m3 * cfg.parachute_drag_area_m2
        self._chute_released_ns: int | None = None   # release accepted (motors cut) at
        self._chute_open_ns: int | None = None       # canopy starts to open at
        self._chute_next_ns: int | None = None       # next step of the inflation ramp

        signs = moment_signs(af)
        partner = {m.number: n.number for m in af.motors for n in af.motors
                   if m.pair == n.pair and m.number != n.number}
        geo = np.zeros((4, ph.N_MOTORS))
        geo[0] = signs[0] * af.moment_arm_m
        geo[1] = signs[1] * af.moment_arm_m
        geo[2] = signs[2]
        geo[3] = [partner[k] - 1 for k in range(1, ph.N_MOTORS + 1)]
        self._geo = mem[sn.M_GEO:sn.M_GEO + 4 * ph.N_MOTORS]
        self._geo[:] = geo.ravel()

        self._x = mem[sn.M_X:sn.M_X + ph.N_STATE]
        self._x[6] = 1.0
        self._mot = mem[sn.M_MOT:sn.M_MOT + 3 * ph.N_MOTORS]
        self._mot[8:16] = 1.0
        self._work = mem[sn.M_WORK:sn.M_WORK + 5 * ph.N_STATE].reshape(5, ph.N_STATE)
        self._buf = mem[sn.M_D:sn.M_D + ph.N_STATE]
        self._row_buf = mem[sn.M_ROW:sn.M_ROW + 13 + 2 * ph.N_MOTORS]   # one state_row: t, 12 body values, speeds, thrusts
        self._controls = mem[sn.M_HELD:sn.M_HELD + ph.N_MOTORS]
        self._cut = mem[sn.M_CUT:sn.M_CUT + ph.N_MOTORS]   # 1.0 where the motor's command is forced to 0
        self._h_s = mem[sn.M_H] = cfg.integration_step_s
        # r22 (cos of the tilt) below which _integrate computes the tilt: cos(limit) plus a margin
        # far above the rounding of acos and degrees
        self._r22_tilt_check = math.cos(math.radians(cfg.crash_tilt_deg)) + 1e-6
        self._steps_of_dt = (0.0, 0, 0.0)            # the last (dt, whole steps, remainder) of _integrate
        self._lockstep_dt = (0.0, 0, 0, 0.0)          # the last (dt_s, its ns, whole steps, remainder) of lockstep
        self._faults: dict[int, tuple[str, float]] = {}
        self._schedule: list[tuple[int, int, int, str, float | None, str]] = []
        self._schedule_seq = 0
        self._listeners: list[Callable[[dict[str, Any]], None]] = []
        self._t_ns = 0
        self._grounded = True
        self._crashed = False
        self._crash_reason: str | None = None
        self._wind = np.array(cfg.wind_ned_m_s, dtype=float)
        self._gust = np.zeros(3)
        self._air = mem[sn.M_AIR:sn.M_AIR + 3]        # the wind the body sees (steady + gust), m/s
        self._air[:] = self._wind + self._gust
        self._gust_step_ns = max(1, round(cfg.gust_update_s * 1e9))
        self._next_gust_ns = self._gust_step_ns
        self._frame: SensorFrame | None = None
        # standard normal draws for NOISE_BLOCK frames at a time, frame after frame (the same
        # numbers as one draw of N_NOISE per frame: the generator fills the block in order)
        self._noise_rows = np.zeros((self._NOISE_BLOCK if cfg.noise else 1, sn.N_NOISE))
        self._noise_flat = self._noise_rows.reshape(-1)
        self._noise_row = len(self._noise_rows) if cfg.noise else 0
        self._noise_on = cfg.noise
        self._voltage_v = cfg.battery_voltage_v
        self._noise_rows_n = len(self._noise_rows) if cfg.noise else -1   # row index at which to draw a block
        levels = mem[sn.M_LEVELS:sn.M_LEVELS + sn.N_LEVELS]
        levels[[sn.S_GYRO, sn.S_ATT, sn.S_POS, sn.S_VEL, sn.S_ACC, sn.S_BARO, sn.S_RPM, sn.S_CUR]] = [
            cfg.gyro_noise_rad_s, cfg.attitude_noise_rad, cfg.position_noise_m, cfg.velocity_noise_m_s,
            cfg.accel_noise_m_s2, cfg.baro_noise_m, cfg.rpm_noise_rpm, cfg.current_noise_a]
        levels[sn.S_KQ] = cfg.motor_torque_constant_nm_a
        self._levels = levels
        self._speed_per_sqrt_c = mem[sn.M_SPEED_PER_SQRT_C] = math.sqrt(af.max_thrust_n / af.thrust_coefficient)

    #: sensor frames whose noise is drawn in one call of the generator
    _NOISE_BLOCK = 64

    # ----- commands and time ---------------------------------------------------
    @property
    def t_s(self) -> float:
        """Simulated time (s); kept internally in integer nanoseconds, so it does not drift."""
        return self._t_ns * 1e-9

    @property
    def _t(self) -> float:
        return self._t_ns * 1e-9

    @property
    def crashed(self) -> bool:
        return self._crashed

    @property
    def crash_reason(self) -> str | None:
        """``"impact"`` (ground hit faster than ``crash_speed_m_s``) or ``"tilt"``."""
        return self._crash_reason

    @property
    def on_ground(self) -> bool:
        return self._grounded

    @property
    def command(self) -> np.ndarray:
        """The normalised thrust command being held (8,)."""
        return self._controls.copy()

    @property
    def faults(self) -> dict[int, tuple[str, float]]:
        """Active faults, motor -> (kind, effectiveness)."""
        return dict(self._faults)

    def add_listener(self, fn: Callable[[dict[str, Any]], None]) -> None:
        """Call ``fn(record)`` for every truth event (fault, clear, take-off, touchdown, crash)."""
        self._listeners.append(fn)

    def _emit(self, record: dict[str, Any]) -> None:
        for fn in self._listeners:
            fn(record)

    def set_command(self, controls: ArrayLike) -> None:
        """Hold the normalised thrusts ``controls`` (8,) in [0, 1] (clipped; NaN -> 0)."""
        c = np.asarray(controls, dtype=float)
        if c.shape != (ph.N_MOTORS,):
            c = c.reshape(-1)
            if c.shape != (ph.N_MOTORS,):
                raise PlantError(f"a command needs {ph.N_MOTORS} values, got {c.size}")
        ph.motor_targets(c, self._controls, self._cut, self._speed_per_sqrt_c, self._mot)

    def lockstep(self, controls: ArrayLike, dt_s: float, state: StateRecorder | None = None) -> SensorFrame:
        """One period of a lockstep loop: the same as ``set_command(controls)``, ``advance(dt_s)``,
        ``state.sample(self)`` (if ``state`` is given) and ``return self.sense()``, in that order.

        When no scheduled fault, gust update or inflation step falls in the step and the
        vehicle is not crashed, the command, the integration, the new instant's readings
        and the state row (if due) take one compiled call
        (:func:`sitl.sensors.lockstep_readings`); a take-off, a touchdown or a tilt near
        the crash limit in the step puts the state back and runs those four calls.
        Same floats, same noise draws, same truth records either way.
        """
        c = np.asarray(controls, dtype=float)
        if dt_s != self._lockstep_dt[0]:
            if c.shape != (ph.N_MOTORS,) or not dt_s > 0.0:
                return self._lockstep_calls(c, dt_s, state)
            self._lockstep_dt = (dt_s, *self._lockstep_steps(dt_s))
        _, step_ns, n, rest = self._lockstep_dt
        t_end = self._t_ns + step_ns
        if self._crashed or c.shape != (ph.N_MOTORS,) or not self._quiet_until(t_end):
            return self._lockstep_calls(c, dt_s, state)
        row = self._noise_row
        if row == self._noise_rows_n:   # (never with noise off: 0 then)
            # drawn now, as sense() would after the step (the generator is the noise's own)
            self._noise_rng.standard_normal(out=self._noise_rows)
            row = self._noise_row = 0
        t_s = t_end * 1e-9
        t_row_s = t_s if state is not None and state.due(t_s) else -1.0
        r = np.zeros(sn.N_READINGS)
        if sn.lockstep_readings(self._mem, c, self._grounded, n, rest,
                                self._r22_tilt_check if self._chute_released_ns is None else -math.inf,
                                self._noise_flat, row * sn.N_NOISE, r, t_row_s) != sn.LOCKSTEP_DONE:
            if t_row_s >= 0.0:
                assert state is not None
                state.undo_due()
            return self._lockstep_calls(c, dt_s, state)
        self._t_ns = t_end
        if self._noise_on:
            self._noise_row = row + 1
        if t_row_s >= 0.0:
            assert state is not None
            state.take(self._row_buf.tolist())
        self._frame = frame = self._frame_of(r)
        return frame

    def _lockstep_steps(self, dt_s: float) -> tuple[int, int, float]:
        """(nanoseconds, whole integration steps, rest in s) of a step of ``dt_s``, as advance and _integrate split it."""
        step_ns = max(1, round(dt_s * 1e9))
        dt = step_ns * 1e-9
        n = int(math.floor(dt / self._h_s + 1e-9))
        return step_ns, n, dt - n * self._h_s

    def _lockstep_calls(self, controls: np.ndarray, dt_s: float, state: StateRecorder | None) -> SensorFrame:
        """:meth:`lockstep` as its four calls."""
        self.set_command(controls)
        self.advance(dt_s)
        if state is not None:
            state.sample(self)
        return self.sense()

    def _update_motor_targets(self) -> None:
        """Recompute which motors are cut (switched off; all under a released parachute) and the speeds."""
        released = self._chute_released_ns is not None
        for i in range(ph.N_MOTORS):
            fault = self._faults.get(i + 1)
            self._cut[i] = 1.0 if released or (fault is not None and fault[0] == "off") else 0.0
        ph.motor_targets(self._controls, self._controls, self._cut, self._speed_per_sqrt_c, self._mot)

    def advance(self, dt_s: float) -> None:
        """Integrate ``dt_s`` seconds, applying scheduled faults at their exact times."""
        if not dt_s > 0.0:
            raise PlantError(f"advance needs a positive step, got {dt_s!r}")
        t_end = self._t_ns + max(1, round(dt_s * 1e9))
        if self._quiet_until(t_end):
            # the common case, the same as the loop below when no event falls in the step
            self._integrate((t_end - self._t_ns) * 1e-9)
            self._t_ns = t_end
            self._frame = None
            return
        while True:
            self._apply_due_faults()
            seg_end = t_end
            if self._schedule and self._schedule[0][0] < seg_end:
                seg_end = self._schedule[0][0]
            if self.config.gusts and self._next_gust_ns < seg_end:
                seg_end = self._next_gust_ns
            if self._chute_next_ns is not None and self._chute_next_ns < seg_end:
                seg_end = self._chute_next_ns
            if seg_end > self._t_ns:
                self._integrate((seg_end - self._t_ns) * 1e-9)
                self._t_ns = seg_end
            if self.config.gusts and self._t_ns >= self._next_gust_ns:
                self._update_gust()
            if self._chute_next_ns is not None and self._t_ns >= self._chute_next_ns:
                self._inflate()
            if self._t_ns >= t_end:
                break
        self._apply_due_faults()
        self._frame = None

    def _quiet_until(self, t_end_ns: int) -> bool:
        """No scheduled fault, gust update or inflation step falls in (now, ``t_end_ns``]."""
        return ((not self._schedule or self._schedule[0][0] > t_end_ns)
                and (not self.config.gusts or self._next_gust_ns > t_end_ns)
                and (self._chute_next_ns is None or self._chute_next_ns > t_end_ns))

    def _integrate(self, dt: float) -> None:
        if self._crashed:
            return
        h = self._h_s
        last_dt, n, rest = self._steps_of_dt
        if dt != last_dt:
            n = int(math.floor(dt / h + 1e-9))
            rest = dt - n * h
            self._steps_of_dt = (dt, n, rest)
        self._rk4_steps(h, n)
        if rest > 1e-12:
            self._rk4_steps(rest, 1)
        if not self._crashed and not self._grounded and self._chute_released_ns is None:
            # (under a released parachute the vehicle falls without control by design:
            # only its touchdown speed is judged)
            qx = self._x.item(7)
            qy = self._x.item(8)
            # a tilt past the limit needs cos(tilt) = r22 below cos(limit): only then the exact test
            if (1.0 - 2.0 * (qx * qx + qy * qy) < self._r22_tilt_check
                    and self._tilt_deg() > self.config.crash_tilt_deg):
                self._crash("tilt", tilt_deg=round(self._tilt_deg(), 2))

    def _rk4_steps(self, step_s: float, count: int) -> None:
        """``count`` RK4 steps of ``step_s``, with the take-off and touchdown events between."""
        while count > 0 and not self._crashed:
            was_grounded = self._grounded
            event, done, grounded = ph.integrate(
                self._x, self._mot, self._geo, self._prm, self._air, step_s, count, was_grounded, self._work)
            self._grounded = bool(grounded)
            if was_grounded and not self._grounded:
                self._emit({"t_s": round(self._t, 6), "kind": "takeoff"})
            count -= done
            if event == ph.EV_TOUCHDOWN:
                self._touchdown()

    def _tilt_deg(self) -> float:
        qx = self._x.item(7)
        qy = self._x.item(8)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        return math.degrees(math.acos(max(-1.0, min(1.0, r22))))

    def _touchdown(self) -> None:
        speed = float(self._x[5])
        tilt = self._tilt_deg()
        chute = self.parachute_open
        where = {"pos_ned_m": [round(float(v), 3) for v in self._x[0:3]]}
        limit = self.config.parachute_landing_speed_m_s if chute else self.config.crash_speed_m_s
        if speed > limit:
            self._crash("impact", speed_m_s=round(speed, 3), tilt_deg=round(tilt, 2), parachute=chute, **where)
        elif tilt > self.config.crash_tilt_deg and not chute:
            self._crash("tilt", speed_m_s=round(speed, 3), tilt_deg=round(tilt, 2), parachute=chute, **where)
        else:
            self._settle_on_ground()
            self._emit({"t_s": round(self._t, 6), "kind": "touchdown", "speed_m_s": round(speed, 3),
                        "parachute": chute, **where})

    def _settle_on_ground(self) -> None:
        yaw = ph.quat_to_euler(self._x[6:10])[2]
        self._x[2] = 0.0
        self._x[3:6] = 0.0
        self._x[6:10] = ph.euler_to_quat(0.0, 0.0, yaw)
        self._x[10:13] = 0.0
        self._grounded = True

    # ----- parachute ---------------------------------------------------------------
    @property
    def parachute_released(self) -> bool:
        """Has a release been accepted (motors cut)?"""
        return self._chute_released_ns is not None

    @property
    def parachute_open(self) -> bool:
        """Has the canopy started to open (its drag acts)?"""
        return self._chute_open_ns is not None and self._t_ns >= self._chute_open_ns

    def release_parachute(self, source: str = "scenario") -> tuple[bool, str]:
        """Release the parachute now (MAV_CMD_DO_PARACHUTE release); returns (accepted, reason).

        As ArduPilot's parachute does: the motors stop at once, the canopy leaves
        ``parachute_delay_s`` later (CHUTE_DELAY_MS) and opens over
        ``parachute_inflation_s``; a release is refused without a parachute
        (``parachute = false``), on the ground, below ``parachute_min_altitude_m``
        above the ground (CHUTE_ALT_MIN) and after a first release. Every request is
        a ``parachute_release`` truth record.
        """
        cfg = self.config
        alt = -float(self._x[2])
        reason = ""
        if not cfg.parachute:
            reason = "no parachute fitted"
        elif self._chute_released_ns is not None:
            reason = "already released"
        elif self._grounded or self._crashed:
            reason = "on the ground"
        elif alt < cfg.parachute_min_altitude_m:
            reason = f"below the minimum altitude ({alt:.1f} m < {cfg.parachute_min_altitude_m} m)"
        accepted = not reason
        self._emit({"t_s": round(self._t, 6), "kind": "parachute_release", "source": source, "accepted": accepted,
                    "altitude_m": round(alt, 3), **({"reason": reason} if reason else {})})
        if accepted:
            self._chute_released_ns = self._t_ns
            self._chute_open_ns = self._t_ns + round(cfg.parachute_delay_s * 1e9)
            self._chute_next_ns = self._chute_open_ns
            self._update_motor_targets()
            self._frame = None
        return accepted, reason or "released"

    #: the canopy's drag area grows in this many steps over parachute_inflation_s
    _INFLATION_STEPS = 10

    def _inflate(self) -> None:
        cfg = self.config
        assert self._chute_open_ns is not None
        if self._t_ns == self._chute_open_ns:
            self._emit({"t_s": round(self._t, 6), "kind": "parachute_deployed",
                        "altitude_m": round(-float(self._x[2]), 3)})
        span = round(cfg.parachute_inflation_s * 1e9)
        frac = 1.0 if span <= 0 else min(1.0, (self._t_ns - self._chute_open_ns) / span + 1.0 / self._INFLATION_STEPS)
        self._prm[ph.P_CHUTE_K] = self._chute_k_full * frac
        self._chute_next_ns = None if frac >= 1.0 else self._t_ns + max(1, span // self._INFLATION_STEPS)
        self._frame = None

    def _crash(self, reason: str, **extra: Any) -> None:
        self._crashed = True
        self._crash_reason = reason
        if self._x[2] >= 0.0:
            self._x[2] = 0.0
        self._x[3:6] = 0.0
        self._x[10:13] = 0.0
        extra.setdefault("pos_ned_m", [round(float(v), 3) for v in self._x[0:3]])
        self._emit({"t_s": round(self._t, 6), "kind": "crash", "reason": reason, **extra})

    def _update_gust(self) -> None:
        cfg = self.config
        a = math.exp(-cfg.gust_update_s / cfg.gust_time_constant_s)
        self._gust = a * self._gust + math.sqrt(1.0 - a * a) * cfg.gust_std_m_s * self._gust_rng.standard_normal(3)
        self._air[:] = self._wind + self._gust
        self._next_gust_ns += self._gust_step_ns

    # ----- faults ----------------------------------------------------------------
    @staticmethod
    def _check_fault(motor: int, kind: str, effectiveness: float | None) -> float:
        if isinstance(motor, bool) or not isinstance(motor, (int, np.integer)) or not 1 <= motor <= ph.N_MOTORS:
            raise PlantError(f"motor {motor!r} is not a motor number 1-{ph.N_MOTORS}")
        if kind not in FAULT_KINDS:
            raise PlantError(f"unknown fault kind {kind!r}; use one of {', '.join(FAULT_KINDS)}")
        if kind == "partial":
            if effectiveness is None or not 0.0 <= float(effectiveness) <= 1.0:
                raise PlantError("a partial fault needs an effectiveness in [0, 1]")
            return float(effectiveness)
        return {"ok": 1.0, "off": 0.0, "stuck": 1.0, "prop_loss": 0.0}[kind]

    def inject_fault(self, motor: int, kind: str, effectiveness: float | None = None,
                     source: str = "scenario", requested_t_s: float | None = None) -> None:
        """Apply a fault to ``motor`` (1-8) now; ``kind="ok"`` clears it.

        ``off``: the motor stops (speed decays with the motor lag, or freewheels with
        ``off_mode="freewheel"``). ``stuck``: speed frozen at its current value.
        ``partial``: thrust and drag torque scaled by ``effectiveness`` at the same
        speed (a damaged propeller). ``prop_loss``: the motor spins as commanded but
        gives no thrust and no drag torque.

        The same fault again on a motor that has it changes nothing and is a
        ``fault_unchanged`` truth record, not a second ``fault_injected`` (which the
        summary would count as a new fault that is never isolated).
        """
        eff = self._check_fault(motor, kind, effectiveness)
        if kind != "ok" and self._faults.get(motor) == (kind, eff):
            self._emit({"t_s": round(self._t, 6), "kind": "fault_unchanged", "motor": int(motor), "type": kind,
                        "source": source})
            return
        i = motor - 1
        if kind == "ok":
            self._faults.pop(motor, None)
        else:
            self._faults[motor] = (kind, eff)
        gain = {"ok": 1.0, "off": 1.0, "stuck": 1.0, "partial": eff, "prop_loss": 0.0}[kind]
        mode = ph.MODE_LAG
        if kind == "stuck":
            mode = ph.MODE_STUCK
        elif kind == "off" and self.config.off_mode == "freewheel":
            mode = ph.MODE_FREEWHEEL
        self._mot[8 + i] = gain
        self._mot[16 + i] = mode
        self._update_motor_targets()
        self._frame = None
        record: dict[str, Any] = {"t_s": round(self._t, 6),
                                  "kind": "fault_cleared" if kind == "ok" else "fault_injected",
                                  "motor": int(motor), "type": kind, "source": source}
        if kind == "partial":
            record["effectiveness"] = eff
        if requested_t_s is not None:
            record["requested_t_s"] = round(float(requested_t_s), 6)
        self._emit(record)

    def schedule_fault(self, t_s: float, motor: int, kind: str, effectiveness: float | None = None,
                       source: str = "scenario") -> None:
        """Apply a fault at simulated time ``t_s`` (now if ``t_s`` is already past)."""
        self._check_fault(motor, kind, effectiveness)
        self._schedule_seq += 1
        self._schedule.append((round(float(t_s) * 1e9), self._schedule_seq, int(motor), kind, effectiveness, source))
        self._schedule.sort()
        self._apply_due_faults()

    def schedule_scenario(self, scenario: Any) -> None:
        """Schedule every ``[[faults]]`` entry of a :class:`sitl.scenario.Scenario`."""
        for f in scenario.faults:
            self.schedule_fault(f.t_s, f.motor, f.type, f.effectiveness, source="scenario")

    def _apply_due_faults(self) -> None:
        while self._schedule and self._schedule[0][0] <= self._t_ns:
            t_req_ns, _, motor, kind, eff, source = self._schedule.pop(0)
            self.inject_fault(motor, kind, eff, source=source, requested_t_s=t_req_ns * 1e-9)

    # ----- state in and out --------------------------------------------------------
    def place(self, pos_ned_m: ArrayLike, euler_rad: ArrayLike = (0.0, 0.0, 0.0),
              vel_ned_m_s: ArrayLike = (0.0, 0.0, 0.0), rates_rad_s: ArrayLike = (0.0, 0.0, 0.0),
              omega_rad_s: ArrayLike | None = None) -> None:
        """Put the vehicle in a given state (tests, special scenarios); z >= 0 is on the ground."""
        self._x[0:3] = np.asarray(pos_ned_m, dtype=float)
        self._x[3:6] = np.asarray(vel_ned_m_s, dtype=float)
        self._x[6:10] = ph.euler_to_quat(*np.asarray(euler_rad, dtype=float))
        self._x[10:13] = np.asarray(rates_rad_s, dtype=float)
        if omega_rad_s is not None:
            self._x[13:21] = np.clip(np.asarray(omega_rad_s, dtype=float), 0.0, self._prm[ph.P_WMAX])
        self._grounded = bool(self._x[2] >= 0.0)
        if self._grounded:
            self._settle_on_ground()
        self._frame = None

    def state_vector(self) -> np.ndarray:
        """A copy of the raw 21-element state (see :mod:`sitl.physics`)."""
        return self._x.copy()

    def derivative(self) -> np.ndarray:
        """dx/dt at the current state and command (21,)."""
        out = np.zeros(ph.N_STATE)
        ph.derivative(self._x, self._mot, self._geo, self._prm, self._air, self._grounded, out)
        return out

    def rotor_thrusts(self) -> np.ndarray:
        """Thrust each rotor produces now (N), coaxial efficiency and faults included."""
        out = np.zeros(ph.N_MOTORS)
        ph.rotor_thrusts(self._x, self._mot, self._geo, self._prm, out)
        return out

    @property
    def truth(self) -> TrueState:
        x = self._x
        return TrueState(
            t_s=self._t, pos_ned_m=x[0:3].copy(), vel_ned_m_s=x[3:6].copy(),
            euler_rad=np.array(ph.quat_to_euler(x[6:10])), rates_rad_s=x[10:13].copy(),
            quat_wxyz=x[6:10].copy(), omega_rad_s=x[13:21].copy(), thrust_n=self.rotor_thrusts(),
            on_ground=self._grounded)

    def state_row(self) -> list[float]:
        """The values of :attr:`truth` as one flat list in ``sitl.truth.STATE_COLUMNS`` order.

        t, position, velocity, Euler angles, rates, rotor speeds, rotor thrusts: the same
        numbers as :attr:`truth` without building its arrays (a state.csv row per call).
        """
        row = self._row_buf
        ph.state_values(self._t_ns * 1e-9, self._x, self._mot, self._geo, self._prm, row)
        return row.tolist()

    def sense(self) -> SensorFrame:
        """The sensor readings at :attr:`t_s`: one noise draw per time instant."""
        if self._frame is not None:
            return self._frame
        row = self._noise_row
        if self.config.noise:
            if row == len(self._noise_rows):
                self._noise_rng.standard_normal(out=self._noise_rows)
                row = 0
            self._noise_row = row + 1
        # one array of readings per frame, the frame's arrays views of it (nobody else holds it)
        r = np.zeros(sn.N_READINGS)
        sn.sensor_readings_at(self._x, self._mot, self._geo, self._prm, self._air, self._grounded,
                              self._noise_flat, row * sn.N_NOISE, self._levels, self._buf, r)
        self._frame = self._frame_of(r)
        return self._frame

    def _frame_of(self, r: np.ndarray) -> SensorFrame:
        """The :class:`SensorFrame` at :attr:`t_s` of readings ``r`` (its arrays are views of ``r``).

        The same object as ``SensorFrame(t_s, roll, ..., pressure_alt_m)``, built slot by slot.
        """
        roll, pitch, yaw, p, q, rr = r[0:6].tolist()
        f = object.__new__(SensorFrame)
        s = _FRAME_SLOTS
        s[0](f, self._t_ns * 1e-9)
        s[1](f, roll)
        s[2](f, pitch)
        s[3](f, yaw)
        s[4](f, p)
        s[5](f, q)
        s[6](f, rr)
        s[7](f, r[6:9])           # position
        s[8](f, r[9:12])          # velocity
        s[9](f, r[12:15])         # specific force
        s[10](f, r[3:6])          # gyro (the rates' array)
        s[11](f, r[15:23])        # rpm
        s[12](f, r[23:31])        # current
        s[13](f, self._voltage_v)
        s[14](f, r.item(31))      # pressure altitude
        return f
