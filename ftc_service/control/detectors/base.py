"""The fault detector's interface: what one control period gives it, what it answers.

:class:`ftc_service.control.core.FlightCore` calls a :class:`Detector` once per period with a
:class:`DetectorInput` (the telemetry of that period and what the core applied over
the last interval: commands, the modelled wrench and rotor speeds) and gets back an
ordered list of :class:`Verdict`: a fault detected, a detection cleared or rejected,
motors isolated (with the speed of those whose rotor is stuck). The core turns the
verdicts into events, grows the failed set, and tells the detector when a new failed
set is in force (:meth:`Detector.reconfigured`). It never looks inside a detector.

Implementations (``ftc_service.detection_*``), selected by name (:data:`DETECTORS`,
:func:`ftc_service.control.parts.build_parts`):

- ``octo``: this project's super-twisting observer, residual-sign isolation and ESC
  rpm channel (:mod:`ftc_service.control.detectors.octo`);
- ``px4``: PX4's ESC-current failure detector (:mod:`ftc_service.control.detectors.px4`);
- ``ardupilot``: ArduPilot's "motor lost" check on its own mixer outputs
  (:mod:`ftc_service.control.detectors.ardupilot`);
- ``none``: nothing is ever detected; ``oracle``: the true faults at the moment of
  injection, told by a simulation harness (:mod:`ftc_service.control.detectors.simple`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ftc_service.control.telemetry import AttitudeSample, EscSample

__all__ = ["DETECTORS", "Channel", "Detector", "DetectorInput", "Exciting", "Verdict", "VerdictKind"]

#: Detector names, in the order reports list them.
DETECTORS = ("octo", "px4", "ardupilot", "none", "oracle")


class VerdictKind(StrEnum):
    """What a detector concluded (event kinds in brackets)."""

    DETECTED = "detected"    # a fault is seen, not yet isolated ("fault_detected")
    ISOLATED = "isolated"    # these motors failed ("fault_isolated", then the switch)
    CLEARED = "cleared"      # a detection dropped: no motor matches ("detection_cleared")
    REJECTED = "rejected"    # an isolation refused, e.g. both rotors of an arm known failed ("isolation_rejected")
    EXCITE = "excite"        # candidate rotors get a short bounded excitation to tell them apart ("excitation")
    LAND = "land"            # the evidence does not single out a lost rotor: land without switching ("land_requested")


class Channel(StrEnum):
    """Which evidence a verdict rests on (the events' ``source``, summary ``channel``)."""

    OBSERVER = "observer"    # attitude dynamics (octo)
    ESC = "esc"              # ESC telemetry: rpm (octo), current (px4)
    MIXER = "mixer"          # the mixer's own outputs (ardupilot)
    ORACLE = "oracle"        # the simulation's truth


@dataclass(frozen=True, slots=True)
class Verdict:
    """One conclusion of one period.

    ``motors`` are 1-based: the motor a detection or a rejection names (empty if none),
    the motors an isolation names. ``stuck`` maps isolated motors whose rotor turns at
    a speed the commands no longer move to that speed (rad/s). ``extra`` goes into the
    event as it is (JSON values).
    """

    kind: VerdictKind
    channel: Channel
    motors: tuple[int, ...] = ()
    stuck: Mapping[int, float] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(slots=True)
class DetectorInput:
    """What one control period gives the detector (read-only for the detector; not frozen
    only because a frozen dataclass costs microseconds to build, once per period).

    Attributes
    ----------
    t_s, dt_s
        Vehicle time of this period and the interval since the last one (s).
    attitude
        The ATTITUDE sample of this period.
    esc
        An ESC sample of this period (rpm, current), or ``None``: the core passes a
        sample once, and only if it belongs to this period (not older than
        ``ESC_MAX_AGE_S``, not stamped after ``t_s``).
    height_m
        Height above the take-off point from the latest position sample (m); ``None``
        before the first one and while the motors are off.
    motors_on
        The flight phase commands the motors (take-off, hover, landing).
    controls
        Normalised thrust commands (8,) held over the last interval (what was sent).
    wrench
        The modelled mean wrench over the last interval, ``[thrust N, roll, pitch, yaw N m]``
        (:class:`ftc_service.control.model.ActuatorModel`).
    omega_model_rad_s
        Modelled rotor speeds (8,) at the end of the interval (rad/s).
    omega_r
        Residual rotor speed Omega_r of equation (5) (rad/s).
    failed
        Motors the core knows failed (1-based, sorted).
    vel_down_m_s
        Vertical speed (m/s, NED down) of a position sample that arrived this period,
        else ``None``.
    """

    t_s: float
    dt_s: float
    attitude: AttitudeSample
    esc: EscSample | None
    height_m: float | None
    motors_on: bool
    controls: np.ndarray
    wrench: np.ndarray
    omega_model_rad_s: np.ndarray
    omega_r: float
    failed: tuple[int, ...]
    vel_down_m_s: float | None = None


@runtime_checkable
class Detector(Protocol):
    """Fault detection and isolation behind one call per control period.

    A detector never touches the allocation or the controller; it may keep the
    observer model's parts it was built with (the octo detector shares the core's
    :class:`ftc_service.control.model.ActuatorModel`).
    """

    #: The detector's name, one of :data:`DETECTORS` (events, summary ``detector``).
    name: str
    #: Six residuals for reports (octo: r1..r6 of (13)); zeros for a detector without any.
    residuals: np.ndarray

    def step(self, inp: DetectorInput) -> list[Verdict]:
        """Judge one period; verdicts in the order they were reached."""
        ...

    def reconfigured(self, t_s: float, failed: tuple[int, ...], stuck: Mapping[int, float]) -> None:
        """A new failed set (with its stuck rotors' speeds, rad/s) is in force from ``t_s``."""
        ...

    def rebaseline(self, attitude: AttitudeSample | None) -> None:
        """The last samples and the commands sent meanwhile do not belong together in
        time (a stall, a gap, a burst): start the evidence afresh from ``attitude``."""
        ...

    def hold_off(self, t_s: float) -> None:
        """Telemetry came back after a gap: no new detection for the detector's hold-off."""
        ...

    def restore(self, failed: tuple[int, ...], stuck: Mapping[int, float]) -> None:
        """A restarted daemon flies on with a failed set from its journal: know it as
        failed (called after the core applied it), with no evidence pending."""
        ...


@runtime_checkable
class Exciting(Protocol):
    """A detector that may ask for a short, bounded excitation of some rotors' commands
    (the octo detector, to tell apart rotor pairs whose losses look alike)."""

    def excitation(self, t_s: float) -> tuple[tuple[int, ...], float] | None:
        """``(motors, extra thrust N each)`` to add to those rotors' commands now, or ``None``."""
        ...
