"""Fault detection and isolation: thresholds, the residual-sign table, the ESC rpm channel.

The sign table is derived, not copied: a loss of thrust on motor i removes the
column ``B[:, i]`` of equations (15)-(16) from the torque, so the measured angular
acceleration falls short of the model's by ``B[1:4, i] T_i / I`` and, with the
residual convention ``r = x - x_hat`` of (13), every residual takes the sign of
``-B[1:4, i]`` (:func:`residual_signatures`). The paper's Table I lists the signs of
B itself: it is this table times -1 (checked in the tests).

Isolation (:class:`ObserverIsolator`) runs in two stages, because the two rotors of a
coaxial pair sit on the same arm and differ only in yaw (docs/core.md, "How it works"):

1. detection: a residual beyond its threshold for ``persistence_samples`` samples;
2. the arm: the signs of the roll and pitch rate residuals (r4, r5, low-pass
   filtered) select the pair whose signature they match, once the residual vector
   lies close to that arm's diagonal. That is the rule of a layout whose arms have
   one sign pair each (the octorotors, a quadrotor X: :func:`arm_directions`); on any
   other (a hexacopter, whose rotors at +-90 degrees have no pitch lever; a flat
   octocopter, two rotors per quadrant) the arm is the one whose direction of the
   (r4, r5) deficit, ``-B[1:3, i] / (Ixx, Iyy)``, lies nearest that of the filtered
   residuals, within a sector derived the same way from ``arm_ratio_min``;
3. the rotor: if both rotors of the arm still run, the yaw residual decides, as soon
   as it is clear of its noise. The yaw residual used here is the innovation of a slow
   yaw-rate predictor (:class:`YawReference`), not the super-twisting r6: one rotor's
   yaw deficit (about 0.6 rad/s^2 at hover) is below the observer's yaw gain
   alpha = 1.7 of (21), so the observer absorbs it within a few samples.

:class:`EscMonitor` is the second channel: a motor whose measured speed stays far
below the speed its command should give (through the motor lag) is failed (``off``).
A motor whose measured speed stays put while it departs from the modelled speed, in
either direction, is ``stuck``: its rotor keeps turning at a speed the commands no
longer move (the core then flies with its thrust as a known constant). A lost
propeller keeps its speed, so only the observer sees it.
"""

from __future__ import annotations

import collections
import functools
import itertools
import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from mixers.airframe import Airframe
from mixers.effectiveness import effectiveness_matrix
from ftc_service.control.loss_fit import LossFitConfig

__all__ = [
    "EscConfig", "EscMonitor", "IsolationConfig", "ObserverIsolator", "Verdict", "YawReference",
    "arm_directions", "arms", "residual_signatures", "signs_name_arms", "RPM_TO_RAD_S"
]

RPM_TO_RAD_S = 2.0 * math.pi / 60.0

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
#: A rate residual threshold (rad/s): beyond 10 rad/s (573 deg/s) a residual comes only
#: from a vehicle tumbling already, a threshold there detects nothing in flight
RateThreshold = Annotated[float, Field(gt=0, le=10.0)]


def residual_signatures(airframe: Airframe) -> np.ndarray:
    """Sign of each residual r1..r6 (rows) for a thrust loss on motor 1..n (columns), (6, n).

    Rows r1..r3 (angles) and r4..r6 (angle rates) carry the sign of ``-B[1:4]`` of the
    fault-free effectiveness matrix: the paper's Table I with the opposite sign.
    """
    s = -np.sign(effectiveness_matrix(airframe)[1:4])
    return np.vstack([s, s])


def arms(airframe: Airframe) -> dict[int, tuple[int, ...]]:
    """Arm number -> its motors (1-based), from the airframe's coaxial partners
    (``Airframe.partners``): arms numbered 1.. in the order of their lowest motor, which
    for the paper's numbering is its pair number."""
    members = sorted({tuple(sorted((m.number, airframe.partners.get(m.number, m.number)))) for m in airframe.motors})
    return {k: tuple(sorted(set(v))) for k, v in enumerate(members, start=1)}


def arm_directions(airframe: Airframe) -> dict[int, float]:
    """Arm number (:func:`arms`) -> angle (rad) of the roll and pitch rate deficit a thrust
    loss on it causes, ``atan2`` of ``-B[2, i] / Iyy`` and ``-B[1, i] / Ixx``: where the
    filtered (r4, r5) points after that loss.

    Raises ValueError if two arms share a direction: their rotors would differ in yaw
    only, and the yaw test separates the two rotors of a coaxial pair only.
    """
    B = effectiveness_matrix(airframe)
    ixx, iyy, _ = airframe.body.inertia_kg_m2
    out = {arm: math.atan2(-float(B[2, ms[0] - 1]) / iyy, -float(B[1, ms[0] - 1]) / ixx)
           for arm, ms in arms(airframe).items()}
    for (a, da), (b, db) in itertools.combinations(out.items(), 2):
        if abs(_angle_between(da, db)) < 1e-6:
            raise ValueError(f"motors {list(arms(airframe)[a])} and {list(arms(airframe)[b])} push roll and pitch "
                             "the same way without being coaxial partners; the observer's isolation tells such "
                             "rotors apart only by the yaw test of a coaxial pair (Motor.partner or pair)")
    return out


def signs_name_arms(airframe: Airframe) -> bool:
    """Whether the signs of r4 and r5 alone name every arm: each arm has a roll and a pitch
    lever and no two arms share a sign pair (the coaxial octorotors, a quadrotor X)."""
    sig = residual_signatures(airframe)
    pairs = [(float(sig[3, ms[0] - 1]), float(sig[4, ms[0] - 1])) for ms in arms(airframe).values()]
    return all(a != 0.0 and b != 0.0 for a, b in pairs) and len(set(pairs)) == len(pairs)


def _angle_between(a: float, b: float) -> float:
    """a - b wrapped to (-pi, pi] (rad)."""
    return math.remainder(a - b, 2.0 * math.pi)


# 19 fields: settings, one per documented tunable of the observer channel (docs/core.md), not state.
class IsolationConfig(BaseModel):
    """Thresholds and timing of the observer channel (all times in s, vehicle time)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rate_threshold_rad_s: tuple[RateThreshold, RateThreshold, RateThreshold] = Field(
        (0.2, 0.2, 0.8), description="|r4|, |r5|, |r6| detection thresholds (paper: 0.2 on roll and pitch rates)")
    angle_threshold_rad: tuple[Pos, Pos, Pos] = Field(
        (0.05, 0.05, 0.3), description="|r1|, |r2|, |r3| detection thresholds")
    persistence_samples: Annotated[int, Field(ge=1)] = Field(
        2, description="consecutive samples beyond a threshold before a detection")
    filter_time_constant_s: Pos = Field(0.01, description="low-pass of r4, r5 for the arm decision")
    arm_min_rad_s: Pos = Field(0.1, description="filtered |r4| or |r5| needed to name the arm")
    arm_ratio_min: Annotated[float, Field(gt=0, le=1)] = Field(
        0.4, description="min(|r4|,|r5|)/max(...) needed: the residual lies near the arm's diagonal")
    uncertain_arm_min_rad_s: Pos = Field(
        0.3, description="filtered |r4| or |r5| needed to name an arm whose only healthy rotor has an uncertain "
        "thrust, or the arm opposite such a rotor")
    isolation_timeout_s: Annotated[float, Field(gt=0, le=2.0)] = Field(
        0.5, description="a detection with no arm after this is cleared")
    yaw_reference_time_constant_s: Pos = Field(
        0.5, description="time constant of the slow yaw-rate predictor whose innovation is the yaw residual")
    yaw_filter_time_constant_s: Pos = Field(0.015, description="low-pass of that innovation")
    yaw_window_s: Pos = Field(0.2, description="the yaw residual is the change of the filtered innovation over this window")
    yaw_threshold_rad_s: Pos = Field(0.05, description="|yaw residual| that picks the rotor within a pair")
    yaw_timeout_s: Pos = Field(0.3, description="after the arm is named, pick by the yaw sign anyway after this")
    thrust_ratio_min: Annotated[float, Field(ge=0, lt=1)] = Field(
        0.25, description="a rotor commanded below this fraction of its partner's thrust cannot be the fault")
    holdoff_s: Annotated[float, Field(ge=0, le=2.0)] = Field(
        0.5, description="no observer detection for this long after a reconfiguration")
    armed_altitude_m: NonNeg = Field(
        0.3, description="above this height (m above the take-off point) the observer channel always runs ...")
    armed_min_height_m: NonNeg = Field(
        0.05, description="... below it, it runs above this height (clear of the ground) ...")
    armed_speed_fraction: NonNeg = Field(
        0.9, description="... while the healthy rotors' mean modelled speed is at least this x the hover speed")
    fit: LossFitConfig = Field(LossFitConfig(), description="the loss-hypothesis fit (ftc_service.control.loss_fit)")


class EscConfig(BaseModel):
    """The ESC rpm channel."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rel_tolerance: Annotated[float, Field(gt=0, lt=1)] = Field(
        0.15, description="failed if measured speed < (1 - rel_tolerance) x modelled speed ...")
    abs_tolerance_rad_s: NonNeg = Field(20.0, description="... and below it by at least this much (rad/s)")
    samples: Annotated[int, Field(ge=1)] = Field(2, description="consecutive ESC samples needed")
    min_speed_fraction: NonNeg = Field(0.3, description="no check while the modelled speed is below this x hover speed")
    stuck_rel_tolerance: Annotated[float, Field(gt=0, lt=1)] = Field(
        0.03, description="stuck if the measured speed departs from the modelled one by more than this fraction ...")
    stuck_abs_tolerance_rad_s: NonNeg = Field(8.0, description="... and by at least this much (rad/s), either way ...")
    stuck_samples: Annotated[int, Field(ge=2)] = Field(
        8, description="... for this many consecutive ESC samples on the same side ...")
    stuck_flat_rad_s: Pos = Field(
        6.0, description="... while those measured speeds stay within this band (rad/s; rpm noise is ~1 rad/s)")


@dataclass(slots=True)
class Verdict:
    """What the observer channel concluded at one sample."""

    kind: str                      # "detected" | "isolated" | "cleared" | "rejected"
    motor: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)


class YawReference:
    """Slow yaw-rate predictor; its innovation, high-passed over a window, is the yaw residual.

    ``r_hat`` follows the model's yaw acceleration and is pulled towards the measured
    yaw rate with time constant ``tc_s``; a sudden yaw-torque deficit then shows up
    in the innovation ``r - r_hat`` as a ramp, low-passed (``filter_s``) and differenced
    over ``window_s`` so that a slow bias (unmodelled drag while yaw spins) cancels.
    """

    def __init__(self, period_s: float, tc_s: float, filter_s: float, window_s: float) -> None:
        self._tc_s = tc_s
        self._filter_s = filter_s
        self._n = max(1, round(window_s / period_s))
        self.reset(0.0)

    def reset(self, r_rad_s: float) -> None:
        self._r_hat = r_rad_s
        self._ema = 0.0
        self._buf = [0.0] * self._n
        self._i = 0
        self.value = 0.0

    def update(self, dt_s: float, r_rad_s: float, r_dot_model: float) -> float:
        """Propagate with the model's yaw acceleration (rad/s^2) and take the sample r (rad/s)."""
        pred = self._r_hat + dt_s * r_dot_model
        innov = r_rad_s - pred
        self._r_hat = pred + innov * min(1.0, dt_s / self._tc_s)
        self._ema += (innov - self._ema) * min(1.0, dt_s / self._filter_s)
        old = self._buf[self._i]
        self._buf[self._i] = self._ema
        self._i = (self._i + 1) % self._n
        self.value = self._ema - old
        return self.value


# 17 fields: the precomputed sign table and arm signatures, the thresholds derived from the
# config (recomputed when it is replaced) and the detection's evidence (candidate and its arm's signs, counts,
# filtered r4 and r5, times): one decision, kept together so a period reads it in one place.
class ObserverIsolator:
    """Detection, arm and rotor decision from the observer's residuals (module docstring).

    :attr:`uncertain` holds motors (1-based) whose thrust the model only knows within a
    bound (set by the core); an arm whose only healthy rotor is one of them, or the arm
    opposite one of them, is named once the filtered r4 or r5 passes
    ``uncertain_arm_min_rad_s`` instead of ``arm_min_rad_s``: the rotor may give less
    than the model has it give (a deficit on its own arm) or more (the signature of a
    deficit on the opposite arm).
    """

    def __init__(self, airframe: Airframe, config: IsolationConfig | None = None) -> None:
        self.config = config or IsolationConfig()
        self.signatures = residual_signatures(airframe)
        self.arms = arms(airframe)
        sig = self.signatures
        # (pair, roll-rate sign, pitch-rate sign, motors) of each arm
        self._arm_signs = [(pair, float(sig[3, ms[0] - 1]), float(sig[4, ms[0] - 1]), ms)
                           for pair, ms in self.arms.items()]
        # layouts whose arms the signs do not name: each arm's direction and its sector
        self._by_signs = signs_name_arms(airframe)
        self._directions = arm_directions(airframe)
        self._half_gap = {a: 0.5 * min((abs(_angle_between(d, e)) for b, e in self._directions.items() if b != a),
                                       default=math.pi)
                          for a, d in self._directions.items()}
        self.uncertain = frozenset()
        self.reset()

    @property
    def uncertain(self) -> frozenset[int]:
        """Motors (1-based) whose thrust the model knows only within a bound (class docstring)."""
        return self._uncertain

    @uncertain.setter
    def uncertain(self, motors: frozenset[int]) -> None:
        self._uncertain = frozenset(motors)
        self._guarded = frozenset(a for m in self._uncertain for a in self._reach_of(m))

    def _reach_of(self, motor: int) -> tuple[int, ...]:
        """The arms whose signature an error of ``motor``'s thrust makes: its own and, if
        one lies in the opposite direction (within that arm's sector), the opposite one."""
        own = next(a for a, ms in self.arms.items() if motor in ms)
        back = self._directions[own] + math.pi
        opposite = min((a for a in self._directions if a != own),
                       key=lambda a: abs(_angle_between(back, self._directions[a])), default=None)
        if opposite is None or abs(_angle_between(back, self._directions[opposite])) > self._half_gap[opposite]:
            return (own,)
        return own, opposite

    @property
    def config(self) -> IsolationConfig:
        """The thresholds and timing; a new one (a ground station's parameter) is used
        from the next sample on, its thresholds included."""
        return self._config

    @config.setter
    def config(self, config: IsolationConfig) -> None:
        self._config = config
        self._thr = (*config.angle_threshold_rad, *config.rate_threshold_rad_s)

    def reset(self) -> None:
        """Back to monitoring (after an isolation, a clear, or a reconfiguration)."""
        self.state = "monitor"
        self._count = 0
        self._f4 = 0.0
        self._f5 = 0.0
        self._t_detect = 0.0
        self._t_arm = 0.0
        self._pair: int | None = None
        self._pair_signs = (0.0, 0.0)
        self._candidates: tuple[int, ...] = ()

    def update(self, t_s: float, dt_s: float, r: Sequence[float], yaw_residual: float,
               healthy: Sequence[bool], omega_rad_s: np.ndarray) -> Verdict | None:
        """One sample: residuals r1..r6, the yaw residual (rad/s), healthy motors, modelled speeds (rad/s)."""
        cfg = self.config
        a = min(1.0, dt_s / cfg.filter_time_constant_s)
        self._f4 += (r[3] - self._f4) * a
        self._f5 += (r[4] - self._f5) * a
        if self.state == "monitor":
            thr = self._thr
            if (abs(r[3]) > thr[3] or abs(r[4]) > thr[4] or abs(r[5]) > thr[5] or abs(r[0]) > thr[0]
                    or abs(r[1]) > thr[1] or abs(r[2]) > thr[2]):
                self._count += 1
            else:
                self._count = 0
            if self._count >= cfg.persistence_samples:
                self.state = "detected"
                self._t_detect = t_s
                return Verdict("detected", extra={"residuals": [round(float(v), 4) for v in r]})
            return None
        if self.state == "detected":
            verdict = self._decide_arm(t_s, healthy, omega_rad_s)
            if verdict is not None:
                return verdict
            if self.state == "detected":
                if t_s - self._t_detect > cfg.isolation_timeout_s:
                    self.reset()
                    return Verdict("cleared", extra={"reason": "no arm matches the residual signs"})
                return None
        if self.state == "arm":
            return self._decide_rotor(t_s, yaw_residual)
        return None

    def _named_arm(self) -> tuple[int, float, float, tuple[int, ...]] | None:
        """The arm (pair, its r4 and r5 signs, its motors) the filtered r4, r5 name now, if any."""
        cfg = self.config
        f4, f5 = self._f4, self._f5
        big, small = (abs(f4), abs(f5)) if abs(f4) >= abs(f5) else (abs(f5), abs(f4))
        if not self._by_signs:
            return self._arm_by_direction(big)
        if big < cfg.arm_min_rad_s or small < cfg.arm_ratio_min * big:
            return None
        for pair, s4, s5, motors in self._arm_signs:
            if s4 * f4 > 0.0 and s5 * f5 > 0.0:
                return pair, s4, s5, motors
        return None  # pragma: no cover - some arm always matches two non-zero signs

    def _arm_by_direction(self, big: float) -> tuple[int, float, float, tuple[int, ...]] | None:
        """The arm whose deficit direction is nearest that of the filtered (r4, r5), if the
        residual is large enough and lies within the arm's sector: the fraction
        ``1 - atan(arm_ratio_min) / (pi/4)`` of half the angle to the nearest other arm
        (on the octorotor's diagonal arms that is the sign rule's own tolerance)."""
        cfg = self.config
        if big < cfg.arm_min_rad_s:
            return None
        angle = math.atan2(self._f5, self._f4)
        arm = min(self._directions, key=lambda a: abs(_angle_between(angle, self._directions[a])))
        share = 1.0 - math.atan(cfg.arm_ratio_min) / (0.25 * math.pi)
        if abs(_angle_between(angle, self._directions[arm])) > share * self._half_gap[arm]:
            return None
        return next(entry for entry in self._arm_signs if entry[0] == arm)

    def _decide_arm(self, t_s: float, healthy: Sequence[bool], omega_rad_s: np.ndarray) -> Verdict | None:
        cfg = self.config
        f4, f5 = self._f4, self._f5
        big = max(abs(f4), abs(f5))
        named = self._named_arm()
        if named is None:
            return None
        pair, s4, s5, motors = named
        extra = {"arm": pair, "r4_filtered": round(f4, 4), "r5_filtered": round(f5, 4)}
        cands = tuple(m for m in motors if healthy[m - 1])
        if not cands:
            self.reset()
            return Verdict("rejected", extra={**extra, "reason": f"both motors of arm {pair} already failed"})
        if pair in self._guarded and big < cfg.uncertain_arm_min_rad_s:
            return None         # within what an uncertain rotor's thrust explains
        if len(cands) == 2:
            # thrust goes with the square of the speed
            ta, tb = float(omega_rad_s[cands[0] - 1]) ** 2, float(omega_rad_s[cands[1] - 1]) ** 2
            if ta < cfg.thrust_ratio_min * tb:
                cands = (cands[1],)
            elif tb < cfg.thrust_ratio_min * ta:
                cands = (cands[0],)
        if len(cands) == 1:
            self.reset()
            return Verdict("isolated", cands[0], extra={**extra, "by": "arm"})
        self.state = "arm"
        self._t_arm = t_s
        self._pair = pair
        self._pair_signs = (s4, s5)
        self._candidates = cands
        self._arm_extra = extra
        return None

    def _arm_still_named(self) -> bool:
        """Do the filtered r4, r5 still name the arm of the pending decision (the arm test of
        :meth:`_decide_arm`)? A lost rotor's roll and pitch deficit is beyond the observer's
        alpha, so its residual stays; a blip of noise (right after a hold-off, on an
        airframe whose cut rotor's partner has an uncertain thrust) is gone by the yaw
        timeout and must not be forced into an isolation."""
        if not self._by_signs:
            named = self._named_arm()
            return named is not None and named[0] == self._pair
        cfg = self.config
        f4, f5 = self._f4, self._f5
        big, small = (abs(f4), abs(f5)) if abs(f4) >= abs(f5) else (abs(f5), abs(f4))
        s4, s5 = self._pair_signs
        return big >= cfg.arm_min_rad_s and small >= cfg.arm_ratio_min * big and s4 * f4 > 0.0 and s5 * f5 > 0.0

    def _decide_rotor(self, t_s: float, yaw_residual: float) -> Verdict | None:
        cfg = self.config
        forced = t_s - self._t_arm > cfg.yaw_timeout_s
        if abs(yaw_residual) < cfg.yaw_threshold_rad_s and not forced:
            return None
        a, b = self._candidates
        extra = {**self._arm_extra, "by": "yaw", "yaw_residual": round(yaw_residual, 4)}
        if forced:
            if not self._arm_still_named():
                self.reset()
                return Verdict("cleared", extra={**extra, "reason": f"the residual that named arm {extra['arm']} "
                                                 "is gone and the yaw residual names no rotor"})
            extra["forced"] = True
        sa = self.signatures[5, a - 1]
        motor = a if sa * yaw_residual > 0.0 else b
        self.reset()
        return Verdict("isolated", motor, extra=extra)


class EscMonitor:
    """Measured rotor speed against the modelled (commanded, lagged) speed, per motor.

    Two verdicts (:meth:`update_kinds`): ``off`` when the measured speed stays far below
    the modelled one (``rel_tolerance``, ``abs_tolerance_rad_s``, ``samples``); ``stuck``
    when it departs from it by ``stuck_rel_tolerance`` / ``stuck_abs_tolerance_rad_s``
    on the same side for ``stuck_samples`` samples while the measured speeds of those
    samples stay within ``stuck_flat_rad_s`` (the rotor ignores its command). The stuck
    test uses each motor's deviation minus the median deviation of the healthy motors:
    a shift common to all rotors is a timing mismatch between the modelled and the measured
    speeds (a late command, a stalled loop in real time), not a rotor ignoring its command;
    the ``off`` test takes a negative median off (all rotors slowed together by the vehicle's
    own failsafe during a stall of the loop are no motor failure; a common excess is not
    taken off, it would make the test more eager). A low
    deviation whose recent samples are flat waits for the stuck verdict instead of
    being called ``off``; an unpowered rotor slows down (a brake in ~10 ms, a freewheel
    ~11 rad/s per 10 ms at hover), so it is never flat. A rotor held below
    ``min_speed_fraction`` x hover speed is as good as stopped and is called ``off``.
    """

    def __init__(self, airframe: Airframe, config: EscConfig | None = None) -> None:
        self._hover_speed = airframe.hover_speed_rad_s
        self._n = airframe.n_motors
        self._rows: collections.deque[list[float]] = collections.deque()
        self.config = config or EscConfig()
        self.reset()

    @property
    def config(self) -> EscConfig:
        """The channel's settings; a new one (a ground station's parameter) is used from the
        next sample on (the flat-speed history keeps its newest ``stuck_samples``)."""
        return self._config

    @config.setter
    def config(self, config: EscConfig) -> None:
        self._config = config
        self._min_speed = config.min_speed_fraction * self._hover_speed
        if self._rows.maxlen != config.stuck_samples:
            self._rows = collections.deque(self._rows, maxlen=config.stuck_samples)

    def reset(self) -> None:
        self._count = [0] * self._n
        self._far = [0] * self._n            # signed count of consecutive far samples
        # the last stuck_samples ESC samples' speeds (rad/s), oldest first: one row per sample
        self._rows = collections.deque(maxlen=self.config.stuck_samples)
        self.stuck_speed_rad_s: dict[int, float] = {}
        self.t_last = -math.inf

    def update(self, rpm: Sequence[float], expected_rad_s: Sequence[float],
               healthy: Sequence[bool]) -> list[int]:
        """Motors (1-based) found failed (off or stuck) by this ESC sample."""
        return [m for m, _ in self.update_kinds(rpm, expected_rad_s, healthy)]

    def update_kinds(self, rpm: Sequence[float] | np.ndarray, expected_rad_s: Sequence[float] | np.ndarray,
                     healthy: Sequence[bool]) -> list[tuple[int, str]]:
        """``(motor, "off" | "stuck")`` found by this ESC sample; a stuck motor's speed (mean
        of the flat samples, rad/s) is left in :attr:`stuck_speed_rad_s`."""
        cfg = self.config
        # plain floats: the same IEEE values, at a fraction of numpy scalars' cost per operation
        speeds = [v * RPM_TO_RAD_S for v in _floats(rpm)]
        expected = _floats(expected_rad_s)
        min_speed = self._min_speed
        out: list[tuple[int, str]] = []
        keep = 1.0 - cfg.rel_tolerance
        n_flat = cfg.stuck_samples
        checked = [speeds[i] - expected[i] for i in range(self._n) if healthy[i] and expected[i] >= min_speed]
        common = _median(checked) if len(checked) >= 3 else 0.0
        dip = min(common, 0.0)
        stuck_rel, stuck_abs, off_abs = cfg.stuck_rel_tolerance, cfg.stuck_abs_tolerance_rad_s, cfg.abs_tolerance_rad_s
        far_count, off_count = self._far, self._count
        rows = self._rows
        rows.append(speeds)
        full = len(rows) == n_flat
        for i in range(self._n):
            exp = expected[i]
            if not healthy[i] or exp < min_speed:
                off_count[i] = 0
                far_count[i] = 0
                continue
            w = speeds[i]
            dev = w - exp - common
            dev_abs = abs(dev)
            if dev_abs > stuck_abs and dev_abs > stuck_rel * exp:      # far, on one side
                side = 1 if dev > 0 else -1
                far = far_count[i] + side if far_count[i] * side > 0 else side
                far_count[i] = far
                if abs(far) >= n_flat and full:
                    hist = self._history(i)
                    if self._flat(hist):
                        # a left fold, as sum() of numpy scalars was (sum() of floats compensates from 3.12)
                        self.stuck_speed_rad_s[i + 1] = functools.reduce(operator.add, hist) / len(hist)
                        out.append((i + 1, "stuck"))
                        continue
            else:
                far_count[i] = 0
            w_own = w - dip  # the rotor's own deficit: a dip common to all is timing
            if w_own < keep * exp and exp - w_own > off_abs:
                off_count[i] += 1
                if off_count[i] >= cfg.samples and not self._flat(self._history(i)):
                    out.append((i + 1, "off"))
            else:
                off_count[i] = 0
        return out

    def _history(self, i: int) -> list[float]:
        """Motor ``i``'s (0-based) measured speeds of the last ``stuck_samples`` ESC samples, oldest first."""
        return [row[i] for row in self._rows]

    def _flat(self, hist: list[float]) -> bool:
        """The recent measured speeds stay within ``stuck_flat_rad_s`` and above the minimum
        speed (a rotor below it is as good as stopped: that is "off", not "stuck")."""
        low = min(hist)
        return max(hist) - low <= self.config.stuck_flat_rad_s and low >= self._min_speed


def _floats(values: Sequence[float] | np.ndarray) -> list[float]:
    """``values`` as a list of Python floats (the same IEEE values as numpy's float64)."""
    if isinstance(values, np.ndarray) and values.dtype == np.float64:
        return values.tolist()
    return np.asarray(values, dtype=float).tolist()


def _median(values: list[float]) -> float:
    """The median as :func:`statistics.median` computes it (the mean of the middle two of an even count)."""
    ordered = sorted(values)
    half = len(ordered) // 2
    if len(ordered) % 2:
        return ordered[half]
    return (ordered[half - 1] + ordered[half]) / 2
