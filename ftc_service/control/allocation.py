"""The allocation strategy's interface, and octo-ftc's own strategy over the offline table.

An :class:`AllocationStrategy` turns the controller's wrench into motor commands for
the failed set in force, and decides what a new failed set does to the mixer
(:meth:`AllocationStrategy.plan`, :meth:`AllocationStrategy.configure`).
:class:`ftc_service.control.core.FlightCore` calls it; it never calls the detector.

:class:`TableAllocation` (detectors ``octo`` and ``oracle``) takes every law from a
prebuilt :class:`mixers.bank.LawBank`: the table law (kind ``table`` or ``qp``) of a
``controllable`` or ``yaw_sacrificed`` set, the best-effort allocator in an emergency
(sets without a law, stuck thrust that cannot be balanced), and the best-effort hover
commands as the fallback of a failed period. A stuck rotor is flown around: its thrust
(from its measured speed) is a known constant the others balance. A failed rotor's live
coaxial partner is relieved (:mod:`ftc_service.control.partner_relief`): the same wrench
with that partner carrying less, so that the arm's next fault leaves less to catch. The baselines'
strategies are in :mod:`ftc_service.control.allocation_baselines`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from mixers.airframe import Airframe
from mixers.allocators import Allocator
from mixers.bank import LawBank
from mixers.effectiveness import effectiveness_matrix, hover_wrench
from ftc_service.control.events import Event
from ftc_service.control.modes import ControlMode, TableStatus, control_mode_of
from ftc_service.control.partner_relief import PartnerRelief

__all__ = ["AllocationStrategy", "Plan", "Reconfiguration", "TableAllocation"]


@dataclass(frozen=True, slots=True)
class Reconfiguration:
    """A new failed set to fly with: its table status and the resulting control mode."""

    failed: tuple[int, ...]
    status: TableStatus          # ``uncontrollable`` if the table has no entry
    control_mode: ControlMode
    stuck: Mapping[int, float]   # failed motors stuck at a speed (rad/s)
    switched: bool = True        # False: the strategy keeps its mixer (the failure is only reported)


@dataclass(frozen=True, slots=True)
class Plan:
    """What a new failed set does: the control mode, whether the mixer switches, and why not."""

    control_mode: ControlMode
    switches: bool = True
    reason: str | None = None


@runtime_checkable
class AllocationStrategy(Protocol):
    """Wrench in, motor commands out, for the failed set in force."""

    #: ``table`` (octo-ftc's), ``px4_pinv``, ``ardupilot_matrix``, ``nominal``.
    name: str

    @property
    def law(self) -> Allocator | None:
        """The prebuilt law of :mod:`mixers.bank` it flies with now (``None``: it has none)."""
        ...

    def plan(self, failed: tuple[int, ...], status: TableStatus) -> Plan:
        """What a switch to ``failed`` (table status ``status``) would do; changes nothing."""
        ...

    def configure(self, t_s: float, recon: Reconfiguration, stuck_rad_s: Mapping[int, float],
                  events: list[Event]) -> ControlMode:
        """Put ``recon`` in force (prebuilt laws only); return the control mode actually flown."""
        ...

    def allocate(self, v: np.ndarray, stuck_rad_s: Mapping[int, float]) -> np.ndarray:
        """Normalised thrust commands (n,) in [0, 1] for the wrench ``v`` (N, N m)."""
        ...

    def observe_rpm(self, omega_rad_s: np.ndarray) -> Mapping[int, float]:
        """Take measured rotor speeds (rad/s); return new speed estimates of stuck rotors."""
        ...

    def fallback(self, failed: tuple[int, ...]) -> np.ndarray:
        """Best-effort hover commands (n,) for ``failed``, prebuilt: the safe output of a failed period."""
        ...

    def hover_commands(self) -> np.ndarray:
        """The commands of the hover wrench with the mixer in force (the command a restart assumes held)."""
        ...


class TableAllocation:
    """octo-ftc's allocation: the offline table's laws, stuck rotors flown around.

    Parameters
    ----------
    airframe
        The vehicle.
    laws
        Its prebuilt allocators (:func:`mixers.bank.law_bank`).
    partner_of
        The other rotor of a motor's coaxial pair (``ActuatorModel.partner_of``).
    """

    name = "table"

    def __init__(self, airframe: Airframe, laws: LawBank, partner_of: Callable[[int], int],
                 relief: PartnerRelief | None = None) -> None:
        self.airframe = airframe
        self.laws = laws
        self._partner_of = partner_of
        self._relief = relief
        self._relieved: tuple[int, ...] | None = None   # the failed set whose partners are relieved now
        self.law: Allocator = laws.primary(())
        self._failed: tuple[int, ...] = ()
        self._stuck: dict[int, list[float]] = {}  # stuck motor -> [sum of its rpm speeds, count]
        self._stuck_cols = np.zeros((4, 0))       # B columns of the stuck rotors (per N of isolated thrust)
        self._stuck_idx = np.zeros(0, dtype=int)
        self._partner_gain: dict[int, float] = {}  # healthy partner of a stuck rotor -> command scale
        self._eta_idx = np.zeros(0, dtype=int)     # rotors with a partial loss (0-based) ...
        self._eta = np.zeros(0)                    # ... and their estimated effectiveness

    def plan(self, failed: tuple[int, ...], status: TableStatus) -> Plan:
        return Plan(control_mode_of(status))

    def configure(self, t_s: float, recon: Reconfiguration, stuck_rad_s: Mapping[int, float],
                  events: list[Event]) -> ControlMode:
        mode = recon.control_mode
        self._failed = recon.failed
        self.law = self.laws.allocator(recon.failed, emergency=mode == ControlMode.EMERGENCY)
        key = tuple(sorted(recon.failed))
        self._relieved = (key if self._relief is not None and self._relief.covers(key) and not recon.stuck
                          and mode != ControlMode.EMERGENCY else None)
        if recon.stuck:
            self._set_stuck(recon.stuck, recon.failed)
            if mode != ControlMode.EMERGENCY and not self._hover_feasible_around_stuck(stuck_rad_s):
                # the others cannot balance the stuck thrust at hover: descend as well as possible
                mode = ControlMode.EMERGENCY
                self.law = self.laws.best_effort(recon.failed)
                events.append(Event(t_s, "emergency_mode", failed=recon.failed,
                                    extra={"status": recon.status, "reason": "stuck rotor thrust cannot be balanced",
                                           "stuck": sorted(recon.stuck)}))
        return mode

    def allocate(self, v: np.ndarray, stuck_rad_s: Mapping[int, float]) -> np.ndarray:
        controls = self._relieve(self.law.allocate(v) if not self._stuck else self._allocate_around_stuck(v, stuck_rad_s))
        if self._eta_idx.size:
            controls = self._compensate(controls)
        return controls

    # ----- partial losses -----------------------------------------------------------
    def set_effectiveness(self, motor: int, eta: float) -> None:
        """``motor`` gives ``eta`` (0-1] of a healthy rotor's thrust and drag for its
        command from now on (a partial loss); 1 forgets it.

        Allocation with that rotor's column of B scaled by ``eta``, in closed form: the
        law in force gives the thrusts ``c`` for ``B c = v``; commanding ``c_k / eta`` on
        the weak rotor gives ``B diag(eta) c' = B c = v`` exactly, while it stays below
        full thrust (a saturated rotor gives what it can and the controller's loops take
        the rest). No solve in the control period; the rotor keeps running.
        """
        eff = dict(zip((int(i) + 1 for i in self._eta_idx), self._eta.tolist()))
        eff[motor] = float(eta)
        eff = {m: e for m, e in eff.items() if e < 1.0}
        self._eta_idx = np.array(sorted(m - 1 for m in eff), dtype=int)
        self._eta = np.array([eff[i + 1] for i in self._eta_idx])

    def _compensate(self, controls: np.ndarray) -> np.ndarray:
        """``controls`` with each partially failed rotor's command divided by its effectiveness (at most 1)."""
        out = np.array(controls, dtype=float)
        for i, eta in zip(self._eta_idx.tolist(), self._eta.tolist()):
            if i + 1 not in self._failed:
                out[i] = min(1.0, out[i] / eta)
        return out

    def observe_rpm(self, omega_rad_s: np.ndarray) -> Mapping[int, float]:
        out = {}
        for m, acc in self._stuck.items():
            acc[0] += float(omega_rad_s[m - 1])
            acc[1] += 1.0
            out[m] = acc[0] / acc[1]
        return out

    def fallback(self, failed: tuple[int, ...]) -> np.ndarray:
        return self.laws.hover_commands(failed)

    def hover_commands(self) -> np.ndarray:
        return self._relieve(np.clip(np.asarray(self.law.allocate(hover_wrench(self.airframe)), dtype=np.float64), 0, 1))

    def _relieve(self, controls: np.ndarray) -> np.ndarray:
        """``controls`` with the live partners of the failed set in force relieved (if any)."""
        if self._relieved is None or self._relief is None:
            return controls
        return self._relief.apply(self._relieved, controls)

    # ----- stuck rotors -----------------------------------------------------------
    def _stuck_thrusts(self, stuck_rad_s: Mapping[int, float]) -> np.ndarray:
        """Isolated thrusts (N) of the stuck rotors, from their measured speeds."""
        kfs = self.airframe.thrust_coefficient
        return np.array([kfs * stuck_rad_s[i + 1] ** 2 for i in self._stuck_idx])

    def _allocate_around_stuck(self, v: np.ndarray, stuck_rad_s: Mapping[int, float]) -> np.ndarray:
        """Allocate ``v - B_k T_k`` over the working rotors; the stuck rotors' thrust is a known constant.

        A stuck rotor is commanded the thrust it gives (so a rotor that comes free keeps
        it); the healthy partner of a spinning stuck rotor keeps the both-spinning
        efficiency, which the allocator (that takes the stuck rotor as failed) does not
        know, hence its command scale ``efficiency_single / efficiency_both``.
        """
        t_stuck = self._stuck_thrusts(stuck_rad_s)
        controls = np.array(self.law.allocate(v - self._stuck_cols @ t_stuck), dtype=float)
        for p, gain in self._partner_gain.items():
            controls[p - 1] = min(1.0, controls[p - 1] * gain)
        controls[self._stuck_idx] = np.clip(t_stuck / self.airframe.max_thrust_n, 0.0, 1.0)
        return controls

    def _set_stuck(self, stuck: Mapping[int, float], failed: tuple[int, ...]) -> None:
        af = self.airframe
        for m, w in stuck.items():
            self._stuck.setdefault(m, [w, 1.0])
        self._stuck_idx = np.array(sorted(m - 1 for m in self._stuck), dtype=int)
        dead = [m for m in failed if m not in self._stuck]
        self._stuck_cols = effectiveness_matrix(af, dead)[:, self._stuck_idx]
        coax = af.coaxial
        w_stop = 0.1 * af.hover_speed_rad_s
        self._partner_gain = {}
        if coax.efficiency_both != coax.efficiency_single:
            for m in self._stuck:
                p = self._partner_of(m)
                if p not in failed and self._stuck[m][0] / self._stuck[m][1] > w_stop:
                    self._partner_gain[p] = coax.efficiency_single / coax.efficiency_both

    def _hover_feasible_around_stuck(self, stuck_rad_s: Mapping[int, float]) -> bool:
        """Can the working rotors hold the hover wrench with the stuck rotors' thrust added?"""
        v = hover_wrench(self.airframe) - self._stuck_cols @ self._stuck_thrusts(stuck_rad_s)
        c = self.law.allocate(v)
        err = self.law.wrench_of(c)[:3] - v[:3]
        return bool(abs(err[0]) < 1e-3 * self.airframe.weight_n and np.abs(err[1:]).max() < 1e-4)
