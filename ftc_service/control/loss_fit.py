"""Which rotors stopped: a least-squares test of loss hypotheses over a short window.

The residual-sign table names one rotor from the signs of the roll and pitch residuals.
Two rotors lost at once give the sum of two columns of B, which on the shipped
airframes either coincides with another pair's sum or cancels in roll, pitch and yaw
(:mod:`mixers.ambiguity`): the signs never decide it. This module compares, over a
window opened when the evidence starts, what the vehicle did with what each hypothesis
(no loss, one rotor, two rotors of the healthy ones) predicts:

* the body rates: ``e(t) = w(t) - w(t0) - integral of w'_model`` (the model's angular
  acceleration for the commanded, lagged rotor thrusts), and for a lost set H the
  prediction ``-I^-1 D_H S(t)`` with ``S(t)`` the integral of the modelled rotor thrusts
  and ``D_H = B(F) - B(F | H)`` (F the known failed set);
* the vertical speed (NED down, at the position samples): ``e_z(t) = v_d(t) - v_d(t0) -
  integral of the model's vertical acceleration`` and the prediction ``D_H[0] S_z(t) / m``
  (``S_z`` the integral of the thrusts times cos(roll) cos(pitch)): thrust is the only
  trace of the pairs whose torques cancel.

Each hypothesis gets a weighted sum of squared errors (one standard deviation per
channel: ``sigma_rate_rad_s``, ``sigma_yaw_rad_s``, ``sigma_vz_m_s``). A pair is decided
when its cost undercuts every other hypothesis by ``decide_margin``. When the best
hypotheses are pairs that predict the same thing (the same class), the candidates are
told apart actively: :meth:`LossFit.excitation` asks for a short, bounded extra thrust
``excite_fraction`` x the nominal hover thrust on one candidate rotor for
``excite_s``; a live rotor answers in the body rates, a lost one does not, and the
costs separate. Each rotor is excited at most once per window, at most
``max_excitations`` per window, never one the fit has already found healthy.

:meth:`LossFit.supports_loss` is the check against a stuck rotor seen without rpm: a
rotor stuck above its command gives the torque pattern of a lost rotor on the opposite
arm, but pushes the vehicle up where a loss lets it sink.

Pure: no clock, no I/O; the caller gives vehicle times and the modelled thrusts.
"""

from __future__ import annotations

import collections
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Annotated, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from mixers.airframe import Airframe
from mixers.effectiveness import effectiveness_matrix, moment_signs

__all__ = ["LossFitConfig", "LossFit", "FitVerdict", "StuckEvidence", "excite_commands"]

Pos = Annotated[float, Field(gt=0)]


# Settings, not state: one validated field per documented threshold and time of the fit.
class LossFitConfig(BaseModel):
    """Thresholds and timing of the loss-hypothesis fit (times in s, vehicle time)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = Field(True, description="run the fit (simultaneous and close double losses)")
    trigger_rate_rad_s: Pos = Field(0.1, description="|roll or pitch rate innovation| over the trigger window that opens a fit")
    trigger_yaw_rad_s: Pos = Field(0.15, description="|yaw rate innovation| over the trigger window that opens a fit")
    trigger_vz_m_s: Pos = Field(0.08, description="|vertical speed innovation| over the trigger window that opens a fit")
    trigger_samples: Annotated[int, Field(ge=1)] = Field(3, description="consecutive periods beyond a trigger threshold")
    trigger_window_s: Pos = Field(0.08, description="the innovations are the change of a slow predictor's error over this")
    reference_time_constant_s: Pos = Field(0.5, description="time constant of the slow predictors")
    sigma_rate_rad_s: Pos = Field(0.03, description="roll, pitch rate error standard deviation")
    sigma_yaw_rad_s: Pos = Field(0.12, description="yaw rate error standard deviation (the stopping rotor's reaction is not modelled)")
    sigma_vz_m_s: Pos = Field(0.015, description="vertical speed error standard deviation")
    min_window_s: Pos = Field(0.03, description="no decision before the window is this long")
    min_vertical_samples: Annotated[int, Field(ge=0)] = Field(
        2, description="no decision before this many vertical speed samples (how many rotors are lost shows there)")
    max_window_s: Pos = Field(0.6, description="a window that decided nothing is closed after this")
    decide_margin: Pos = Field(30.0, description="cost gap (chi-square units) by which a pair must beat every other hypothesis")
    evidence_min: Pos = Field(200.0, description="cost gap by which the best hypothesis must beat 'no loss'")
    misfit_per_sample: Pos = Field(6.0, description="best cost per sample above this: the window does not fit a loss (restart it)")
    stuck_check_samples: Annotated[int, Field(ge=1)] = Field(
        4, description="samples of the window before a sign-table isolation is checked against the fit")
    check_lookback_samples: Annotated[int, Field(ge=0, le=20)] = Field(
        4, description="the check window starts this many periods before the detection (the loss acted before it)")
    stuck_scale_min: float = Field(
        0.35, description="a sign-table isolation whose rotor's fitted loss is below this fraction of a whole loss is refused ...")
    stuck_scale_accept: float = Field(
        0.6, description="... one at or above this goes out at once; in between it waits for stuck_check_final_samples")
    stuck_check_final_samples: Annotated[int, Field(ge=1)] = Field(
        8, description="samples of the check window for the final word on a scale between the two")
    explained_min: Annotated[float, Field(gt=0, lt=1)] = Field(
        0.9, description="a hypothesis is decided only if it explains this fraction of the 'no loss' cost")
    check_wait_s: Pos = Field(
        0.05, description="a sign-table isolation waits at most this long for the check (then goes out unchecked)")
    decide_scale_min: Annotated[float, Field(gt=0, le=1)] = Field(
        0.75, description="a hypothesis is decided only if the data show at least this much of its whole loss")
    excite_fraction: Annotated[float, Field(gt=0, le=1)] = Field(
        0.5, description="excitation: extra thrust on one candidate rotor, times the nominal hover thrust")
    excite_s: Pos = Field(0.05, description="excitation duration")
    excite_settle_s: Pos = Field(0.015, description="wait after an excitation before a decision")
    max_excitations: Annotated[int, Field(ge=0, le=8)] = Field(4, description="excitations per window at most")
    holdoff_s: Annotated[float, Field(ge=0)] = Field(0.05, description="no new window this long after a reconfiguration")
    partner_rule: bool = Field(
        True, description="decide the loss of a failed rotor's coaxial partner on its own signature (the arm's next fault)")
    partner_min_window_s: Pos = Field(
        0.015, description="the partner rule decides from a window this long (no vertical sample needed) ...")
    partner_evidence_min: Pos = Field(
        200.0, description="... on this cost gap to 'no loss' (a single known signature needs less than evidence_min)")
    partner_trigger_rad_s: Pos = Field(
        0.04, description="a window opens when the roll and pitch rate innovation along a watched partner's loss exceeds this ...")
    partner_trigger_samples: Annotated[int, Field(ge=1)] = Field(2, description="... for this many periods")
    stuck_thrust_min_fraction: Annotated[float, Field(ge=0, le=1)] = Field(
        0.3, description="the stuck hypothesis: a rotor turning at a constant thrust of at least this x the nominal hover thrust ...")
    stuck_thrust_tolerance_fraction: Annotated[float, Field(ge=0, le=1)] = Field(
        0.15, description="... within this x the nominal hover thrust of the range of its modelled thrust (0.25 s means) in the last 30 s")
    sigma_pair_yaw_rad_s: Pos = Field(
        0.03, description="yaw rate error standard deviation when the two rotors of an arm are told apart, stuck or partly lost")
    stuck_manoeuvre_fraction: Pos = Field(
        0.25, description="the total modelled thrust moved by more than this x the weight in the last 0.2 s ...")
    stuck_manoeuvre_tolerance_fraction: Annotated[float, Field(ge=0, le=1)] = Field(
        0.5, description="... then the stuck thrust's tolerance is this x the nominal hover thrust")
    stuck_margin: Pos = Field(
        20.0, description="cost gap (chi-square units) by which 'another rotor stuck' and 'the named one lost' are told apart ...")
    stuck_ratio: Annotated[float, Field(gt=0, lt=1)] = Field(
        0.6, description="... and 'stuck' must leave at most this fraction of the loss's cost")
    stuck_pair_margin: Pos = Field(
        40.0, description="a stuck rotor is named only where its coaxial partner stuck leaves this much more cost")
    stuck_wait_s: Pos = Field(0.15, description="a sign-table isolation waits at most this long for that decision")
    partial_scale_max: Annotated[float, Field(gt=0, lt=1)] = Field(
        0.5, description="a fitted loss below this fraction of a whole one is a partial loss: compensated, not cut ...")
    partial_check_samples: Annotated[int, Field(ge=1)] = Field(
        16, description="... estimated over at least this many samples of the check window ...")
    partial_scale_min: Annotated[float, Field(ge=0, lt=1)] = Field(
        0.1, description="... and at least this fraction of a whole loss (less names nothing)")
    partial_explained_min: Annotated[float, Field(gt=0, lt=1)] = Field(
        0.6, description="... and explain at least this fraction of the 'no loss' cost")
    partial_effectiveness_min: Annotated[float, Field(gt=0, le=1)] = Field(
        0.4, description="the allocation never assumes a running rotor gives less than this fraction of its thrust")


@dataclass(slots=True)
class FitVerdict:
    """What the fit concluded: ``kind`` ``"isolated"`` (``motors``) or ``"excite"`` (one rotor)."""

    kind: str
    motors: tuple[int, ...] = ()
    extra: dict[str, object] = field(default_factory=dict)


_ZERO4 = (0.0, 0.0, 0.0, 0.0)

#: a check window's data for the stuck hypothesis: rate errors (n, 3), thrust integrals
#: (n, m), times (n,), vertical errors (k,), their weight, their thrust integrals (k, m),
#: tilt-weighted times (k,), modelled thrusts (n, m)
_StuckData = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]


class _SlowReference:
    """A predictor pulled towards the measurement with a long time constant; its error,
    differenced over a window, is the innovation that opens a fit (as the yaw reference).

    Four channels (roll, pitch, yaw rate, vertical speed) as plain floats: the vertical
    speed may be missing in a period (it comes at the position samples only)."""

    def __init__(self, n: int) -> None:
        self._n = max(1, n)
        self.reset(_ZERO4)

    def reset(self, x: Sequence[float]) -> None:
        self.x_hat = tuple(float(v) for v in x)
        self._buf = [_ZERO4] * self._n
        self._ema = _ZERO4
        self._i = 0
        self._filled = 0

    def update(self, dt_s: float, p: float, q: float, r: float, vz: float | None,
               p_dot: float, q_dot: float, r_dot: float, vz_dot: float,
               tc_s: float) -> tuple[float, float, float, float]:
        """Propagate over ``dt_s`` with the rates of change ``*_dot`` and take the sample
        (body rates ``p, q, r``, vertical speed ``vz``, ``None`` in a period without a
        position sample); return the innovation's change over the window (zeros until full)."""
        gain = dt_s / tc_s
        if not gain < 1.0:      # min(1.0, dt_s / tc_s), as min() picks
            gain = 1.0
        h0, h1, h2, h3 = self.x_hat
        p0 = h0 + dt_s * p_dot
        p1 = h1 + dt_s * q_dot
        p2 = h2 + dt_s * r_dot
        p3 = h3 + dt_s * vz_dot
        i0, i1, i2 = p - p0, q - p1, r - p2
        if vz is not None:
            i3 = vz - p3
            self.x_hat = (p0 + i0 * gain, p1 + i1 * gain, p2 + i2 * gain, p3 + i3 * gain)
        else:                   # the vertical speed comes at 50 Hz only: its channel keeps its last innovation
            self.x_hat = (p0 + i0 * gain, p1 + i1 * gain, p2 + i2 * gain, p3)
            i3 = self._ema[3]
        ema = self._ema = (i0, i1, i2, i3)
        i = self._i
        old = self._buf[i]
        self._buf[i] = ema
        i += 1
        self._i = 0 if i == self._n else i
        if self._filled < self._n:
            self._filled += 1
            if self._filled < self._n:
                return _ZERO4
        return (i0 - old[0], i1 - old[1], i2 - old[2], i3 - old[3])


class _ThrustRange:
    """Each rotor's lowest and highest mean modelled thrust (N) over blocks of ``block_s``, the
    last ``n_blocks`` of them (30 s): the thrusts a rotor that sticks may keep (it sticks at
    a speed it had; block means, so that a transient of a few periods does not count)."""

    def __init__(self, n_motors: int, block_s: float = 0.25, n_blocks: int = 120) -> None:
        self._block_s = block_s
        self._means: collections.deque[list[float]] = collections.deque(maxlen=n_blocks)
        self._sum = [0.0] * n_motors
        self._count = 0
        self._end = -math.inf

    def add(self, t_s: float, thrust_n: Sequence[float]) -> None:
        if t_s >= self._end:
            if self._count:
                self._means.append([x / self._count for x in self._sum])
            self._sum = [0.0] * len(self._sum)
            self._count = 0
            self._end = t_s + self._block_s
        self._sum = [a + x for a, x in zip(self._sum, thrust_n)]
        self._count += 1

    def range_n(self, i: int) -> tuple[float, float]:
        """(lowest, highest) block-mean modelled thrust of rotor ``i`` (0-based) over the span
        kept, the current block's mean included."""
        values = [b[i] for b in self._means]
        if self._count:
            values.append(self._sum[i] / self._count)
        return (min(values), max(values)) if values else (math.inf, -math.inf)


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    """Sum of the products, added in order (as numpy's dot of two short vectors adds them)."""
    total = 0.0
    for x, y in zip(a, b):
        total += x * y
    return total


# 18 fields: the window's data series (rate and vertical errors, thrust integrals, times,
# thrusts), their running integrals and two caches; one window's evidence, read by the fit.
class _Window:
    """Data of one window: rate errors and thrust integrals (every period), vertical ones
    (at the position samples), all from the window's first sample, for ``n_motors`` rotors."""

    def __init__(self, t_s: float, rates: Sequence[float], vz: float | None, n_motors: int,
                 whiten: bool = True) -> None:
        self.t0 = t_s
        self.whiten = whiten        # fitted with the zero's shared noise taken out (:func:`_whiten`)
        self._w0 = np.array(rates, dtype=float)
        self._int_w = np.zeros(3)
        self._int_s = np.zeros(n_motors)
        self._vz0 = vz
        self._int_z = 0.0
        self._int_sz = np.zeros(n_motors)
        self.e: list[np.ndarray] = []
        self.s: list[np.ndarray] = []
        self.ez: list[float] = []
        self.sz: list[np.ndarray] = []
        # time (s) and tilt-weighted time from the window's zero, for the stuck hypothesis
        self._tau = 0.0
        self._tau_z = 0.0
        self.tau: list[float] = []
        self.tau_z: list[float] = []
        self.thrust: list[np.ndarray] = []      # the modelled rotor thrusts of each row (N)
        self._e_rows = np.zeros((0, 3))
        self._sq = np.zeros((0, 0, 3))

    def rate_errors(self) -> np.ndarray:
        """``e`` as an (n, 3) array; rows added since the last call are appended, not rebuilt."""
        done = len(self._e_rows)
        if done < len(self.e):
            self._e_rows = np.concatenate((self._e_rows, np.array(self.e[done:])))
        return self._e_rows

    def weighted_errors(self, g_rot: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``(e - s g_rot^T)^2 w`` for each hypothesis: the weighted squared rate errors,
        (H, n, 3), for the hypotheses ``g_rot`` (H, 3, 8, each hypothesis' rate change per
        N s), the same over the window's life (a new failed set closes it), and the
        weights ``w`` (3,).

        Each row depends on its own rate error and thrust integral only: a row is
        computed once, by the same einsum and elementwise operations over the new rows
        (elementwise the same floats as over all of them)."""
        done = self._sq.shape[1]
        if done < len(self.s):
            e_new = self.rate_errors()[None, done:]
            pred = np.einsum("hcm,nm->hnc", g_rot, np.array(self.s[done:]))
            rows = (e_new - pred) ** 2 * w
            self._sq = rows if done == 0 else np.concatenate((self._sq, rows), axis=1)
        return self._sq

    def add(self, dt: float, rates: Sequence[float], accel: Sequence[float], az: float,
            thrust_n: Sequence[float] | np.ndarray, vz: float | None, tilt_cos: float) -> None:
        thrust = np.asarray(thrust_n, dtype=float)
        self._int_w += dt * np.asarray(accel, dtype=float)
        self._int_s += dt * thrust
        self._int_z += dt * az
        self._int_sz += dt * tilt_cos * thrust
        self._tau += dt
        self._tau_z += dt * tilt_cos
        self.tau.append(self._tau)
        self.thrust.append(thrust)
        self.e.append(np.asarray(rates, dtype=float) - self._w0 - self._int_w)
        self.s.append(self._int_s.copy())
        if vz is not None:
            if self._vz0 is None:       # the first position sample of the window is its zero
                self._vz0 = vz
                self._int_z = 0.0
                self._int_sz = np.zeros(len(self._int_s))
                self._tau_z = 0.0
            else:
                self.ez.append(vz - self._vz0 - self._int_z)
                self.sz.append(self._int_sz.copy())
                self.tau_z.append(self._tau_z)


# Over 15 fields: the fit keeps the airframe constants and prebuilt matrices it uses every
# period, the failed set and the hypotheses under test with their evidence, and the decision's
# timing and excitation; the window and the slow reference are parts of their own already.
class LossFit:
    """The fit of the module docstring for one airframe.

    Per control period, :meth:`update` with the measured body rates, the model's angular
    acceleration (rad/s^2) for the commanded torque, the modelled rotor thrusts (N) and,
    when a position sample arrived, the vertical speed (m/s, NED down) and the
    attitude's cos(roll) cos(pitch). It returns a :class:`FitVerdict` or ``None``;
    :meth:`excitation` gives the extra thrust (N) to add to a rotor's command now.
    ``decidable(failed)`` says whether a failed set may be the outcome of a pair decision
    (the core: the table flies it with roll and pitch control, ``controllable`` or
    ``yaw_sacrificed``); default: every set. ``yaw_free(failed)`` says whether that set
    is flown without yaw control (``yaw_sacrificed``; default: none): two pairs whose
    thrust, roll and pitch coincide and one of which leaves such a set are never told
    apart by the yaw channel alone (the one the fit trusts least, ``sigma_yaw_rad_s``:
    wrong, it flies a yaw-free mixer with a live yaw rotor set, or the reverse), only
    after an excitation of a rotor one holds alive and the other not.
    """

    def __init__(self, airframe: Airframe, config: LossFitConfig | None = None, period_s: float = 0.005,
                 decidable: Callable[[tuple[int, ...]], bool] | None = None,
                 yaw_free: Callable[[tuple[int, ...]], bool] | None = None) -> None:
        self.airframe = airframe
        self._decidable = decidable or (lambda failed: True)
        self._yaw_free = yaw_free or (lambda failed: False)
        self.config = cfg = config or LossFitConfig()
        self._inv_inertia = 1.0 / np.asarray(airframe.body.inertia_kg_m2, dtype=float)
        self._mass = airframe.body.mass_kg
        self._g = airframe.body.gravity_m_s2
        self._nominal_n = airframe.weight_n / (airframe.n_motors * airframe.coaxial.efficiency_both)
        self._stuck_t_min_n = cfg.stuck_thrust_min_fraction * self._nominal_n
        self._stuck_known: frozenset[int] = frozenset()
        #: motors whose thrust is in doubt (a partial loss compensated on their arm): any thrust
        #: up to full is one they may have stuck at (set by the detector)
        self.suspects: frozenset[int] = frozenset()
        self._kfs = airframe.thrust_coefficient
        # a stuck rotor's speed does not change: the reaction torque the model gives it (the
        # rotor inertia times its modelled acceleration, signed by its spin) is absent
        self._reaction = airframe.rotor.inertia_kg_m2 * moment_signs(airframe)[2] * self._inv_inertia[2]
        self._range = _ThrustRange(airframe.n_motors)
        self._partners = airframe.partners
        self._collective: collections.deque[float] = collections.deque(maxlen=40)   # the last 0.2 s's total thrust
        self._ref = _SlowReference(round(cfg.trigger_window_s / period_s))
        # the last periods' data, for a check window that starts before the detection
        self._recent: collections.deque[tuple[float, float, tuple[float, float, float], tuple[float, float, float],
                                              float, Sequence[float], float | None, float]] = collections.deque(
            maxlen=cfg.check_lookback_samples + 1)
        self._w_rate = 1.0 / np.array([cfg.sigma_rate_rad_s, cfg.sigma_rate_rad_s, cfg.sigma_yaw_rad_s]) ** 2
        self._w_pair = 1.0 / np.array([cfg.sigma_rate_rad_s, cfg.sigma_rate_rad_s, cfg.sigma_pair_yaw_rad_s]) ** 2
        # B of every failed set: a switch only subtracts prebuilt matrices
        n = airframe.n_motors
        self._b = {frozenset(s): effectiveness_matrix(airframe, s)
                   for k in range(n + 1) for s in itertools.combinations(range(1, n + 1), k)}
        self.set_failed(())

    # ----- known failed set -------------------------------------------------------
    def set_failed(self, failed: tuple[int, ...], t_s: float = -math.inf, stuck: Sequence[int] = ()) -> None:
        """The known failed set changed (a reconfiguration at ``t_s``): new hypotheses.
        ``stuck``: those failed motors whose rotor turns at a constant speed (the model's
        thrust for them is an estimate :meth:`stuck_evidence` may correct)."""
        self._stuck_known = frozenset(stuck) & frozenset(failed)
        f = frozenset(failed)
        self.failed = f
        healthy = [m for m in range(1, self.airframe.n_motors + 1) if m not in f]
        hyps: list[tuple[int, ...]] = [()]
        hyps += [(m,) for m in healthy]
        hyps += list(itertools.combinations(healthy, 2))
        self.hypotheses = hyps
        # a pair is decided only where its set can be flown with roll and pitch control
        # (``decidable``): an arm or worse is how a single loss with a model error (a
        # coasting rotor) would look, and must not be taken for a pair
        self._pair_ok = [len(h) == 2 and self._decidable(tuple(sorted(f | frozenset(h)))) for h in hyps]
        # the live coaxial partners of failed rotors: each arm's most likely next fault
        self._watched = [i for i, h in enumerate(hyps) if len(h) == 1 and self._partners.get(h[0]) in f]
        # both live rotors of one arm: the whole arm at once (flown by the spinning descent)
        self._arms = {i: (hyps.index((h[0],)), hyps.index((h[1],))) for i, h in enumerate(hyps)
                      if len(h) == 2 and self._partners.get(h[0]) == h[1]}
        self._twins = self._twins_of(f, hyps)
        b0 = self._b[f]
        # the unit roll and pitch rate direction of each watched partner's loss (its trigger)
        dirs = [-b0[1:3, hyps[i][0] - 1] * self._inv_inertia[:2] for i in self._watched]
        self._watch_dirs = [(float(d[0] / n), float(d[1] / n)) for d in dirs if (n := math.hypot(d[0], d[1])) > 0.0]
        self._fired_partner = 0
        d = np.array([b0 - self._b.get(f | frozenset(h), b0) for h in hyps])     # (H, 4, 8)
        self._g_rot = -d[:, 1:4, :] * self._inv_inertia[None, :, None]           # rate change per N s
        self._g_z = d[:, 0, :] / self._mass                                       # down speed per N s
        self._b_thrust_list = b0[0].tolist()       # thrust per N of each rotor's thrust
        self._b_rot = b0[1:4] * self._inv_inertia[:, None]        # rate change per N s of each rotor
        self._t_quiet = t_s + self.config.holdoff_s
        self._fired = 0
        self._check: _Window | None = None
        self._recent.clear()
        self.close()

    def _twins_of(self, f: frozenset[int], hyps: list[tuple[int, ...]]) -> list[tuple[int, ...]]:
        """For each hypothesis, the pair hypotheses (indices) that only an excitation tells
        apart from it: the same thrust, roll and pitch at equal rotor thrusts (within 5 % of
        one rotor's), and either the same yaw as well (e.g. one rotor of each of two opposite
        arms, of opposite spins: nothing but the vertical shows), or one of the two leaving
        a yaw-free set (``yaw_free``); empty for the others.

        Between such twins the data differ only where the rotors' commands differ, and in
        closed loop those differences follow the measurement noise the controller reacts
        to: a fit that decides on them names a pair by the noise (seed 10 of the
        simultaneous campaign named {1, 6} for {3, 8} by a margin of 72)."""
        b0 = self._b[f]
        free = [len(h) == 2 and self._yaw_free(tuple(sorted(f | frozenset(h)))) for h in hyps]
        sums = [(b0 - self._b.get(f | frozenset(h), b0)).sum(axis=1) for h in hyps]   # (4,) per N of each rotor
        tol = 0.05 * float(np.abs(b0[1:3]).max())
        tol_yaw = 0.05 * float(np.abs(b0[3]).max())
        out: list[tuple[int, ...]] = []
        for i, h in enumerate(hyps):
            out.append(tuple(j for j, g in enumerate(hyps)
                             if j != i and len(h) == len(g) == 2
                             and (free[i] or free[j] or abs(sums[i][3] - sums[j][3]) < tol_yaw)
                             and abs(sums[i][0] - sums[j][0]) < tol * 6.0
                             and float(np.abs(sums[i][1:3] - sums[j][1:3]).max()) < tol))
        return out

    def _unresolved_twins(self, best: int) -> list[int]:
        """``best``'s twins (:meth:`_twins_of`) that no excitation of this window has told
        apart from it (no excited rotor is alive under one and lost under the other)."""
        hb = set(self.hypotheses[best])
        excited = set(self._excited)
        return [j for j in self._twins[best] if not (hb ^ set(self.hypotheses[j])) & excited]

    def close(self) -> None:
        """Forget the open window (a decision, a clear, a reconfiguration, a gap)."""
        self._win: _Window | None = None
        self._excited: list[int] = []
        self._rounds: list[tuple[int, ...]] = []
        self._excite: tuple[tuple[int, ...], float, float] | None = None   # motors, start, end
        self._cleared_healthy: set[int] = set()

    def reset(self, rates: Sequence[float], vz: float | None) -> None:
        """Restart the slow predictors from measurements (after a gap) and close the window."""
        self._ref.reset((*rates, vz if vz is not None else 0.0))
        self._recent.clear()
        self.close()

    # ----- one period ---------------------------------------------------------------
    def update(self, t_s: float, dt_s: float, rates: Sequence[float], accel_model: Sequence[float],
               thrust_n: Sequence[float] | np.ndarray, vz_m_s: float | None, tilt_cos: float, trigger: bool = False, singles: bool = False,
               partner_only: bool = False) -> FitVerdict | None:
        """Take one period's data; ``trigger`` opens a window (another channel's detection).

        ``singles``: a single rotor may be decided too (the sign table's channel is blind,
        e.g. in its hold-off after a switch); otherwise only pairs are, and a single loss
        is left to the sign table. ``partner_only``: only the partner rule may decide
        (:meth:`_partner_verdict`; the model of the other rotors is not trusted now).
        """
        cfg = self.config
        thrust = thrust_n.tolist() if isinstance(thrust_n, np.ndarray) else thrust_n
        az_model = self._g - tilt_cos * _dot(self._b_thrust_list, thrust) / self._mass
        p, q, r = rates
        p_dot, q_dot, r_dot = accel_model
        d0, d1, d2, d3 = self._ref.update(dt_s, p, q, r, vz_m_s, p_dot, q_dot, r_dot, az_model,
                                          cfg.reference_time_constant_s)
        self._recent.append((t_s, dt_s, (p, q, r), (p_dot, q_dot, r_dot), az_model, thrust, vz_m_s, tilt_cos))
        self._range.add(t_s, thrust)
        self._collective.append(sum(thrust))
        chk = self._check
        if chk is not None:
            chk.add(dt_s, rates, accel_model, az_model, thrust_n, vz_m_s, tilt_cos)
        elif trigger and cfg.enabled:
            self._check = self._check_window()
        if not trigger:
            self._check = None
        if self._win is None:
            if not cfg.enabled:
                return None
            if t_s < self._t_quiet:
                return None
            fired = (abs(d0) > cfg.trigger_rate_rad_s or abs(d1) > cfg.trigger_rate_rad_s
                     or abs(d2) > cfg.trigger_yaw_rad_s or abs(d3) > cfg.trigger_vz_m_s)
            self._fired = self._fired + 1 if fired else 0
            # a watched partner's loss opens a window sooner: along its known signature
            along = cfg.partner_rule and any(d0 * u0 + d1 * u1 > cfg.partner_trigger_rad_s for u0, u1 in self._watch_dirs)
            self._fired_partner = self._fired_partner + 1 if along else 0
            if (self._fired >= cfg.trigger_samples or trigger
                    or self._fired_partner >= cfg.partner_trigger_samples):
                self._fired = self._fired_partner = 0
                self._win = _Window(t_s, rates, vz_m_s, self.airframe.n_motors)
            return None
        self._win.add(dt_s, rates, accel_model, az_model, thrust_n, vz_m_s, tilt_cos)
        return self._decide(t_s, singles, partner_only)

    def _check_window(self) -> _Window:
        """The check window of a detection: from ``check_lookback_samples`` periods back
        (those periods' data replayed), so that the check has the loss's first effects
        at the moment the sign table names the rotor instead of gathering them after."""
        recent = iter(self._recent)        # holds this period's data at least
        t0, _, rates0, _, _, _, vz0, _ = next(recent)
        # ordinary least squares: the shape tests of the check (a stuck rotor's torque that
        # grows from nothing against a loss's, ``stuck_scale_min``, ``stuck_margin``) were
        # set on it, and the whitening moves them
        win = _Window(t0, rates0, vz0, self.airframe.n_motors, whiten=False)
        for _, dt, rates, accel, az, thrust, vz, tilt_cos in recent:
            win.add(dt, rates, accel, az, thrust, vz, tilt_cos)
        return win

    @property
    def open(self) -> bool:
        """Is a fit window open?"""
        return self._win is not None

    def _fitted_scale(self, win: _Window, i: int) -> float | None:
        """Least-squares scale of hypothesis ``i``'s prediction over ``win`` (1: a whole loss)."""
        fit = self._projection(win, i)
        return None if fit is None else fit[0] / fit[1]

    def _projection(self, win: _Window, i: int) -> tuple[float, float] | None:
        """``(num, den)`` of hypothesis ``i``'s prediction ``p`` over ``win`` with the weights of
        :meth:`costs` (the vertical channel from two samples on): ``sum w e p`` and
        ``sum w p^2``, so that its least-squares scale is ``num / den`` and the scale ``s``
        leaves the 'no loss' cost less ``2 s num - s^2 den`` (``None``: no prediction)."""
        rows = self._rows(win)
        p = rows.s @ self._g_rot[i].T                           # (n, 3)
        w = self._w_rate
        num = float((rows.e * p * w).sum())
        den = float((p * p * w).sum())
        if len(rows.ez) >= 2:
            pz = rows.sz @ self._g_z[i]
            num += float((rows.ez * pz).sum()) / self.config.sigma_vz_m_s ** 2
            den += float((pz * pz).sum()) / self.config.sigma_vz_m_s ** 2
        return (num, den) if den > 0.0 else None

    def costs(self) -> np.ndarray:
        """Weighted squared error of every hypothesis over the open window, shape (H,)."""
        cfg = self.config
        win = self._win
        assert win is not None
        # the rows' squared errors, less what the zero's noise shared by all rows adds
        # (:func:`_whiten`): sum r^2 - (sum r)^2 / (n + 1) per axis, r = e - p
        assert win.whiten
        cost = win.weighted_errors(self._g_rot, self._w_rate).sum(axis=(1, 2))
        r_sum = win.rate_errors().sum(axis=0)[None] - self._g_rot @ np.array(win.s).sum(axis=0)   # (H, 3)
        cost = cost - (r_sum ** 2 * self._w_rate).sum(axis=1) / (len(win.e) + 1)
        if win.ez:
            ez = np.array(win.ez)
            pz = self._g_z @ np.array(win.sz).T                 # (H, nz)
            rz = ez[None] - pz
            cost = cost + ((rz ** 2).sum(axis=1) - rz.sum(axis=1) ** 2 / (len(ez) + 1)) / cfg.sigma_vz_m_s ** 2
        return np.asarray(cost, dtype=float)

    def _decide(self, t_s: float, singles: bool, partner_only: bool = False) -> FitVerdict | None:
        cfg = self.config
        win = self._win
        assert win is not None
        age = t_s - win.t0
        exc = self._excite
        if exc is not None and t_s < exc[2] + cfg.excite_settle_s:
            return None
        self._excite = None
        watch = self._watched if cfg.partner_rule else ()
        if age < (min(cfg.min_window_s, cfg.partner_min_window_s) if watch else cfg.min_window_s):
            return None
        if len(self.hypotheses) < 2:      # every rotor already failed: nothing left to tell apart
            self.close()
            return None
        cost = self.costs() if watch or not partner_only else None
        if watch and cost is not None:
            found = self._partner_verdict(win, cost, age)
            if found is not None:
                self.close()
                return found
        if partner_only:
            if age >= 2 * cfg.min_window_s:
                self.close()        # the partner's loss shows within this: a fresh window for a later one
            return None
        if age < cfg.min_window_s or len(win.ez) < cfg.min_vertical_samples:
            return None
        assert cost is not None
        return self._judge(t_s, win, age, cost, singles)

    def _judge(self, t_s: float, win: _Window, age: float, cost: np.ndarray, singles: bool) -> FitVerdict | None:
        """The general rules over an open window of ``age`` with the hypotheses' ``cost``: a
        decidable pair (or, with ``singles``, one rotor), the whole arm, an excitation, or
        nothing yet (the window closes when it explains nothing or nothing fits)."""
        cfg = self.config
        order = np.argsort(cost)
        best, second = int(order[0]), int(order[1])
        hb = self.hypotheses[best]
        n = len(win.e) + len(win.ez)
        extra: dict[str, object] = {"window_s": round(age, 4), "cost": round(float(cost[best]), 1),
                                    "runner_up": list(self.hypotheses[second]),
                                    "margin": round(float(cost[second] - cost[best]), 1),
                                    "evidence": round(float(cost[0] - cost[best]), 1),
                                    "excited": list(self._excited)}
        if age >= 2 * cfg.min_window_s and (best == 0 or cost[best] > cfg.misfit_per_sample * n):
            # nothing to explain (the trigger was noise), or the window straddles a change:
            # open a new one on fresh evidence, so that a loss after it has a window from its start
            self.close()
            return None
        strong = (cost[0] - cost[best] >= cfg.evidence_min
                  and cost[best] <= (1.0 - cfg.explained_min) * cost[0])
        if strong and best:
            # a whole loss of those rotors, not part of one (a partial loss of one rotor can
            # look like part of a pair's)
            scale = self._fitted_scale(win, best)
            strong = scale is not None and scale >= cfg.decide_scale_min
            extra["scale"] = None if scale is None else round(scale, 3)
        twins = self._unresolved_twins(best)
        # one rotor against its coaxial partner differs in yaw only, the channel trusted least:
        # twice the margin (naming the wrong one cuts a live rotor and flies the dead one)
        margin = (2.0 * cfg.decide_margin if len(hb) == 1 and self.hypotheses[second] == (self._partners.get(hb[0]),)
                  else cfg.decide_margin)
        if ((self._pair_ok[best] or (singles and len(hb) == 1)) and strong and not twins
                and cost[second] - cost[best] >= margin):
            self.close()
            return FitVerdict("isolated", hb, extra)
        if (cfg.partner_rule and best in self._arms and strong and cost[second] - cost[best] >= cfg.decide_margin
                and self._arm_beats_its_rotors(win, float(cost[0]), float(cost[best]), self._arms[best])):
            self.close()
            return FitVerdict("isolated", hb, {**extra, "rule": "arm"})
        if self._pair_ok[best] and strong:
            ties = [self.hypotheses[int(i)] for i in order[1:]
                    if cost[int(i)] - cost[best] < cfg.decide_margin or int(i) in twins]
            if all(len(h) == 2 for h in ties):
                motors = self._pick_excitation(hb, ties)
                if motors:
                    self._excited.extend(motors)
                    self._rounds.append(motors)
                    self._excite = (motors, t_s, t_s + cfg.excite_s)
                    extra["candidates"] = [list(h) for h in (hb, *ties)]
                    return FitVerdict("excite", motors, extra)
        if age > cfg.max_window_s:
            self.close()
        return None

    def _arm_beats_its_rotors(self, win: _Window, null: float, arm_cost: float, singles: tuple[int, int]) -> bool:
        """The whole arm at once: its pair beats each of its rotors' losses by ``decide_margin``
        even at the largest scale a rotor's loss can show (``1 / decide_scale_min``): a single
        loss with a model error is never taken for the arm, which only the spinning descent flies."""
        cfg = self.config
        cap = 1.0 / cfg.decide_scale_min
        for i in singles:
            fit = self._projection(win, i)
            if fit is None:
                return False
            num, den = fit
            s = min(max(num / den, 0.0), cap)
            if null - 2.0 * s * num + s * s * den - arm_cost < cfg.decide_margin:
                return False
        return True

    def _partner_verdict(self, win: _Window, cost: np.ndarray, age: float) -> FitVerdict | None:
        """The loss of a failed rotor's live coaxial partner, on its known signature.

        An arm's second rotor is its most likely next fault, and the vehicle that lost a
        whole arm has a fraction of a second before only a spinning descent can catch it
        (docs/core.md, the whole arm): the partner's loss is decided as soon as it
        explains the window (:meth:`_single_verdict` with ``partner_evidence_min``), from
        ``partner_min_window_s`` on.
        """
        return self._single_verdict(win, cost, age, self._watched, self.config.partner_evidence_min, "partner")

    def _single_verdict(self, win: _Window, cost: np.ndarray, age: float, candidates: Sequence[int],
                        evidence_min: float, rule: str) -> FitVerdict | None:
        """One rotor's loss among ``candidates`` (hypothesis indices of single rotors), at its
        least-squares scale (a rotor slowing down after its cut takes its thrust gradually):
        it lowers the 'no loss' cost by ``evidence_min``, explains ``explained_min`` of it,
        shows ``decide_scale_min`` to its inverse of a whole loss, and beats by
        ``decide_margin`` (twice that against its coaxial partner, from which it differs in
        yaw only) every other hypothesis but the pairs that hold it and cannot be flown
        (a single loss with a model error looks like those; no decision could fly them)."""
        cfg = self.config
        hyps = self.hypotheses
        null = float(cost[0])
        for i in candidates:
            fit = self._projection(win, i)
            if fit is None:
                continue
            num, den = fit
            scale, gain = num / den, num * num / den
            c = null - gain
            if (gain < evidence_min or c > (1.0 - cfg.explained_min) * null
                    or not cfg.decide_scale_min <= scale <= 1.0 / cfg.decide_scale_min):
                continue
            m = hyps[i][0]
            twin = (self._partners.get(m),)
            if any(cost[j] - c < (2.0 * cfg.decide_margin if hyps[j] == twin else cfg.decide_margin)
                   for j in range(1, len(hyps)) if j != i and (m not in hyps[j] or self._pair_ok[j])):
                continue
            return FitVerdict("isolated", (m,), {"rule": rule, "window_s": round(age, 4), "cost": round(c, 1),
                                                 "evidence": round(gain, 1), "scale": round(scale, 3)})
        return None

    def _pick_excitation(self, best: tuple[int, ...], ties: list[tuple[int, ...]]) -> tuple[int, ...]:
        """Rotors to excite at once so that every tied hypothesis predicts a different answer.

        A hypothesis H predicts an answer only from the excited rotors it holds alive, so
        exciting the set X, H predicts the sum of the columns (roll, pitch, yaw
        acceleration per N, over their noise) of X without H. The chosen X (one to three
        rotors not excited yet in this window) makes the closest two of those predictions
        as far apart as possible: the two pairs of a coinciding class need one rotor, the
        four cancelling pairs three (and never both rotors of a cancelling pair, whose
        answers cancel). At most ``max_excitations`` rounds per window.
        """
        cfg = self.config
        if len(self._rounds) >= cfg.max_excitations:
            return ()
        hyps = [best, *ties]
        pool = sorted({m for h in hyps for m in h} - set(self._excited))
        sigma = np.array([cfg.sigma_rate_rad_s, cfg.sigma_rate_rad_s, cfg.sigma_yaw_rad_s])
        cols = self._b_rot / sigma[:, None]                       # (3, 8)
        found: tuple[int, ...] = ()
        best_sep = 0.0
        for k in (1, 2, 3):
            for xs in itertools.combinations(pool, k):
                preds = [cols[:, [m - 1 for m in xs if m not in h]].sum(axis=1) for h in hyps]
                sep = min(float(np.linalg.norm(a - b)) for a, b in itertools.combinations(preds, 2))
                if sep > best_sep * 1.05:
                    found, best_sep = xs, sep
        return found if best_sep > 0.0 else ()

    def excitation(self, t_s: float) -> tuple[tuple[int, ...], float] | None:
        """``(motors, extra thrust N)`` to add to those rotors' commands at ``t_s``, or ``None``."""
        exc = self._excite
        if exc is None or not exc[1] <= t_s < exc[2]:
            return None
        return exc[0], self.config.excite_fraction * self._nominal_n

    @property
    def check_samples(self) -> int:
        """Samples in the check window (0 if none is open)."""
        return 0 if self._check is None else len(self._check.e)

    def loss_scale(self, motor: int) -> float | None:
        """How much of a whole loss of ``motor`` the check window shows (least squares, 1 = all of it).

        The check window opens with the other channel's detection (``trigger`` rising)
        and lasts while it is pending. Its rotational and vertical data against the
        prediction of that rotor's loss, scaled: about 1 for a rotor that stopped (0.65-1.1
        measured, a coasting rotor the least), about 0.15-0.3 when the torque that set off
        the detection is not a lost rotor's but a rotor stuck above its command, whose
        pattern is that of a loss on the opposite arm but which grows from nothing.
        ``None`` before ``stuck_check_samples`` samples.
        """
        cfg = self.config
        win = self._check
        if win is None or len(win.e) < cfg.stuck_check_samples:
            return None
        return self._fitted_scale(win, self.hypotheses.index((motor,)))

    def _rows(self, win: "_Window") -> "_Rows":
        """A window's rows as arrays, whitened where the window is (:func:`_whiten`; empty
        vertical ones where no vertical sample came)."""
        n_motors = self.airframe.n_motors
        ez = np.array(win.ez) if win.ez else np.zeros(0)
        sz = np.array(win.sz) if win.sz else np.zeros((0, n_motors))
        rows = (win.rate_errors(), np.array(win.s), np.array(win.tau), ez, sz, np.array(win.tau_z))
        return _Rows(*(_whiten(r) for r in rows)) if win.whiten else _Rows(*rows)

    def partial_fit(self, motor: int) -> tuple[float, float] | None:
        """``(scale, cost)`` of ``motor``'s loss over the check window with the vertical speed
        (:func:`_scaled_fit`): a negative scale is a rotor giving more than the model has it
        give (an effectiveness estimated too low); ``None`` before ``stuck_check_samples``."""
        win = self._check
        if win is None or len(win.e) < self.config.stuck_check_samples or motor in self.failed:
            return None
        j = self.hypotheses.index((motor,))
        rows = self._rows(win)
        return _scaled_fit(rows.e, self._w_rate, rows.s @ self._g_rot[j].T, rows.ez,
                           1.0 / self.config.sigma_vz_m_s ** 2, rows.sz @ self._g_z[j])

    def stuck_evidence(self, motor: int, suspect: bool = False, own: bool = False) -> StuckEvidence | None:
        """The check window of a sign-table isolation of ``motor`` against "another rotor is
        stuck" (:class:`StuckEvidence`); ``None`` before ``stuck_check_samples`` samples.

        A rotor stuck at a constant thrust gives no torque until its command moves away
        from that thrust; then the torque of the difference, which for a rotor left above
        its command is the sign pattern of a loss on the opposite arm. Its rates fit that
        loss (0.6-0.7 of a whole one, as large as a coasting rotor's) but its thrust pushes
        the vehicle up where a loss lets it sink, and its torque grows with the command's
        departure where a loss's follows the lost rotor's thrust: the stuck hypothesis,
        one constant thrust per rotor, fits it better than the loss does. ``suspect``: a
        stuck rotor is suspected already (an isolation was refused for it), so any thrust
        up to full is a thrust it may have stuck at, not only the recent ones. ``own``: the
        named rotor and its partner are candidates too (a rotor of an arm compensated for a
        partial loss, about to be cut: stuck below its command, it showed as that loss).

        The named rotor's coaxial partner's loss is fitted too (``partner``,
        ``partner_scale``; ``partner_gain``: how much less cost it leaves than the named
        rotor's, with the pair weights): the two differ in yaw only, which a partial loss,
        small in yaw, leaves to a window longer than the sign table's. The pair weights
        trust the yaw rate as the roll and pitch rates (``sigma_pair_yaw_rad_s``): what
        makes it the fit's least trusted channel, a stopping rotor's unmodelled reaction
        torque, is absent from a rotor that keeps turning (stuck, or partly failed).
        """
        cfg = self.config
        win = self._check
        if win is None or len(win.e) < cfg.stuck_check_samples:
            return None
        assert not win.whiten       # the stuck candidates add their reaction rows unwhitened
        rows = self._rows(win)
        e, s, ez, sz = rows.e, rows.s, rows.ez, rows.sz
        wz = 1.0 / cfg.sigma_vz_m_s ** 2
        w, w_pair = self._w_rate, self._w_pair

        def loss(m: int, weights: np.ndarray) -> tuple[float, float]:
            j = self.hypotheses.index((m,))
            return _scaled_fit(e, weights, s @ self._g_rot[j].T, ez, wz, sz @ self._g_z[j])

        scale, loss_cost = loss(motor, w)
        partner = self.airframe.partners.get(motor, motor)
        partner_scale, partner_gain = 0.0, -math.inf
        if partner != motor and partner not in self.failed:
            partner_scale, partner_cost = loss(partner, w_pair)
            partner_gain = loss(motor, w_pair)[1] - partner_cost
        null_cost = float((e * e * w).sum()) + wz * float((ez * ez).sum())
        data: _StuckData = (e, s, rows.tau, ez, wz, sz, rows.tau_z, np.array(win.thrust))
        fits: dict[int, tuple[float, float]] = {}
        for m in range(1, self.airframe.n_motors + 1):
            if (own or m not in {motor, partner}) and (m not in self.failed or m in self._stuck_known):
                fit = self._stuck_candidate(m, data, suspect)
                if fit is not None:
                    fits[m] = fit
        if not fits:
            return StuckEvidence(loss_cost, scale, math.inf, 0, 0.0, null_cost, len(ez), partner=partner,
                                 partner_gain=partner_gain, partner_scale=partner_scale)
        best = min(fits, key=lambda m: fits[m][0])
        known = [m for m in self._stuck_known if m in fits and fits[m][0] <= fits[best][0] + cfg.stuck_margin]
        if known:               # a known stuck rotor's thrust is off: likelier than a second stuck rotor
            best = min(known, key=lambda m: fits[m][0])
        other = self.airframe.partners.get(best, best)
        # the arm's two rotors differ in yaw only, where a stuck rotor's excess is small
        pair_gap = fits[other][0] - fits[best][0] if other != best and other in fits else math.inf
        cost, t_n = fits[best]
        return StuckEvidence(loss_cost, scale, cost, best, t_n, null_cost, len(ez), partner=partner,
                             partner_gain=partner_gain, partner_scale=partner_scale,
                             stuck_known=best in self._stuck_known, pair_gap=pair_gap,
                             suspect=best in self.suspects)

    def _stuck_candidate(self, m: int, data: _StuckData, suspect: bool = False
                         ) -> tuple[float, float] | None:
        """``(cost, thrust N)`` of "rotor ``m`` stuck" over a check
        window's data, or ``None`` where the fitted thrust is one it has not had lately (it
        cannot have stuck there) or below ``stuck_thrust_min_fraction`` (that is a loss).

        The prediction: the rate errors ``g_k (T tau - S_k)`` (:func:`_stuck_fit`) plus, on
        yaw, the reaction torque the model gave the rotor's modelled speed changes and a
        stuck rotor does not give. A known stuck rotor (failed, turning) is fitted with the
        fault-free column of B and any thrust in range: the model's thrust for it is the
        estimate made at its isolation."""
        cfg = self.config
        e, s, tau, ez, wz, sz, tau_z, thrust = data
        k = m - 1
        known = m in self._stuck_known
        b = self._b[frozenset()] if known else self._b[self.failed]
        g_k = b[1:4, k] * self._inv_inertia
        gz_k = -float(b[0, k]) / self._mass
        omega = np.sqrt(np.maximum(thrust[:, k], 0.0) / self._kfs)
        e = e.copy()
        e[:, 2] += self._reaction[k] * (omega - omega[0])
        cost, t_n = _stuck_fit(e, self._w_rate, g_k, s[:, k], tau, ez, wz, gz_k, sz[:, k], tau_z)
        if known or suspect or m in self.suspects:
            lo, hi = self._stuck_t_min_n, self.airframe.max_thrust_n
        else:
            tol = cfg.stuck_thrust_tolerance_fraction * self._nominal_n
            coll = self._collective
            if coll and (max(coll) - min(coll)) > cfg.stuck_manoeuvre_fraction * self.airframe.weight_n:
                # the commands all moved at once (a landing starts, a leg ends): the excess of a
                # stuck rotor appears within a few periods and its early estimate is rough
                tol = cfg.stuck_manoeuvre_tolerance_fraction * self._nominal_n
            lo, hi = self._range.range_n(k)
            lo, hi = max(lo - tol, self._stuck_t_min_n), hi + tol
        if not lo <= t_n <= hi:
            return None
        return cost, t_n


@dataclass(frozen=True, slots=True)
class StuckEvidence:
    """A sign-table isolation's check window against two explanations (:meth:`LossFit.stuck_evidence`).

    ``loss_cost``: weighted squared error (chi-square units, the fit's sigmas) left by the
    named rotor's loss at the fitted ``loss_scale`` (1: a whole loss, below 1: part of
    one); ``stuck_cost``: that left by the best other rotor, ``stuck_motor``, turning at
    a constant ``stuck_thrust_n`` (N) whatever it is commanded; ``null_cost``: no fault.
    """

    loss_cost: float
    loss_scale: float
    stuck_cost: float
    stuck_motor: int
    stuck_thrust_n: float
    null_cost: float
    vertical_samples: int
    partner: int = 0
    partner_gain: float = -math.inf
    stuck_known: bool = False
    pair_gap: float = math.inf
    suspect: bool = False
    partner_scale: float = 0.0


class _Rows(NamedTuple):
    """A window's rows as arrays (:meth:`LossFit._rows`): rate errors (n, 3), thrust
    integrals (n, motors), time from the zero (n,); the vertical ones likewise (nz, ...)."""

    e: np.ndarray
    s: np.ndarray
    tau: np.ndarray
    ez: np.ndarray
    sz: np.ndarray
    tau_z: np.ndarray


def _whiten(rows: np.ndarray) -> np.ndarray:
    """Rows of a window (along axis 0) with the correlation their shared zero gives them
    taken out, for a least-squares fit.

    Every row is measured from the window's first sample (its rates, its vertical speed),
    so that sample's noise is in every row: with white noise of variance v per sample
    the rows' covariance is v (I + 1 1^T), not v I, and an unweighted fit counts that one
    sample's noise once per row, as if it were evidence that grows with the window. The
    whitening matrix (I + 1 1^T)^(-1/2) = I - c 1 1^T, c = (1 - 1 / sqrt(n + 1)) / n, makes
    the rows' squared sum the generalised least-squares cost sum r^2 - (sum r)^2 / (n + 1).
    It is linear, so a fit of whitened data and predictions is the fit of the correlated
    ones. (Seed 7 of the simultaneous campaign: the fit named {3, 6} for {3, 5} by a
    margin of 60 that was that noise.)"""
    n = len(rows)
    if n == 0:
        return rows
    c = (1.0 - 1.0 / math.sqrt(n + 1.0)) / n
    return rows - c * rows.sum(axis=0)


def _scaled_fit(e: np.ndarray, w: np.ndarray, p: np.ndarray, ez: np.ndarray, wz: float,
                pz: np.ndarray) -> tuple[float, float]:
    """``(scale, cost)``: the least-squares scale of a loss's predicted rate errors ``p``
    (n, 3) and vertical speed errors ``pz`` against the measured ``e``, ``ez`` (weights
    ``w`` per rate axis, ``wz`` vertical), and the weighted squared error it leaves."""
    den = float((p * p * w).sum()) + wz * float((pz * pz).sum())
    scale = (float((e * p * w).sum()) + wz * float((ez * pz).sum())) / den if den > 0.0 else 0.0
    return scale, float(((e - scale * p) ** 2 * w).sum()) + wz * float(((ez - scale * pz) ** 2).sum())


def _stuck_fit(e: np.ndarray, w: np.ndarray, g_k: np.ndarray, s_k: np.ndarray, tau: np.ndarray,
               ez: np.ndarray, wz: float, gz_k: float, sz_k: np.ndarray, tau_z: np.ndarray) -> tuple[float, float]:
    """``(cost, thrust N)`` of "rotor k turns at a constant thrust T while the model has it
    follow its command", fitted by least squares over one window.

    The model's rate change from rotor k is ``g_k S_k(t)`` (``S_k`` the integral of its
    modelled thrust); the rotor gave ``g_k T t`` instead, so the rate error is ``g_k (T
    tau - S_k)``; the vertical speed error likewise ``gz_k (T tau_z - Sz_k)`` (``gz_k``
    the down speed per N s of its thrust, negative). Linear in T: one closed-form step.
    """
    a = tau[:, None] * g_k[None, :]                         # (n, 3): d e / d T
    c = e + s_k[:, None] * g_k[None, :]                      # e with the model's share of k put back
    az = gz_k * tau_z
    cz = ez + gz_k * sz_k
    den = float((a * a * w).sum()) + wz * float((az * az).sum())
    if den <= 0.0:
        return math.inf, 0.0
    t_n = (float((a * c * w).sum()) + wz * float((az * cz).sum())) / den
    cost = float(((c - t_n * a) ** 2 * w).sum()) + wz * float(((cz - t_n * az) ** 2).sum())
    return cost, t_n


def excite_commands(controls: np.ndarray, motors: tuple[int, ...], thrust_n: float, max_thrust_n: float) -> np.ndarray:
    """``controls`` (normalised, (n,)) with ``thrust_n`` more on each of ``motors``, or that
    much less where more would pass full thrust: the excitation stays within [0, 1]."""
    out = np.array(controls, dtype=float)
    d = thrust_n / max_thrust_n
    for m in motors:
        c = out[m - 1]
        out[m - 1] = c + d if c + d <= 1.0 else max(0.0, c - d)
    return out
