"""The detector registry: one entry per detector, and everything that names detectors
derives from it.

An entry (:class:`DetectorEntry`) holds a detector's name, a one-line summary, its own
settings section of :class:`ftc_service.control.core.CoreConfig` (``[core.<key>]``, if
it has one), its builder (the detector and the allocation strategy it flies with) and
the ground-station parameters that retune it live. From the entries come:

- the names ``ftc simulate --detector`` and campaign specs accept (:func:`names`), and
  those the daemon's setting ``detector`` accepts (``names(daemon=True)``: not the
  ``oracle``, which needs the simulation's truth);
- :class:`~ftc_service.control.core.CoreConfig`'s detector sections (``px4``, ``ardupilot``);
- :func:`ftc_service.control.parts.build_parts`, which builds an entry's parts;
- the ground-station parameter table's detector rows (``FTC_ISO_*``, ``FTC_ESC_*``,
  :mod:`ftc_service.gcs.setup`);
- the list of docs/core.md, "Parts" (tests/test_detector_registry.py compares them).

Adding a detector: write its module (a :class:`~ftc_service.control.detectors.base.Detector`
and, if it has any, its settings model) and add its entry and builder here (or
:func:`register` it). A builder imports what it builds inside its body, so a daemon
flying another detector does not load it; the settings models are imported with the
registry (pydantic models of light modules: the daemon's start-up closure stays free of
solvers, tests/test_architecture.py).

What a builder may hand its detector is the interface rule of
:class:`~ftc_service.control.detectors.base.Detector`: the core's actuator model only as
:class:`~ftc_service.control.detectors.base.SharedActuators`, and an allocation strategy
only if the builder built it for this detector.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pydantic import BaseModel

from mixers.airframe import Airframe
from mixers.bank import LawBank
from mixers.errors import MixersError
from mixers.table import MixerTable, TableStatus
from ftc_service.control.allocation import AllocationStrategy, TableAllocation
from ftc_service.control.allocation_baselines import ArduPilotConfig
from ftc_service.control.detectors.base import Detector
from ftc_service.control.detectors.px4 import Px4Config
from ftc_service.control.model import ActuatorModel
from ftc_service.control.partner_relief import PartnerRelief
from ftc_service.control.settings import CoreSettings

__all__ = ["BuildContext", "Builder", "DetectorEntry", "GcsParam", "SettingsSection", "entries", "entry", "names",
           "register", "unregister", "check_airframe"]


@dataclass(frozen=True, slots=True)
class SettingsSection:
    """A detector's own section of :class:`~ftc_service.control.core.CoreConfig`
    (``[core.<key>]`` in a settings file), with its pydantic model and description."""

    key: str
    model: type[BaseModel]
    doc: str


@dataclass(frozen=True, slots=True)
class GcsParam:
    """One ground-station parameter of a detector: PARAM_ID ``name`` (at most 16
    characters) is ``field`` (``name[i]`` or ``name[i,j]``: elements of a vector field) of
    the settings the detector's :meth:`~ftc_service.control.detectors.base.Detector.tunable`
    returns for ``section``; left out while that returns ``None``.

    Its range is ``limits`` (within the field's own constraints; ``None``: the field's
    closed bounds), in control periods of the running core if ``per_period`` (the limits
    are then seconds: a count of samples, one per period at most); ``why`` ties the range
    to the physics or the code (docs/daemon.md, "Parameters")."""

    name: str
    section: str
    field: str
    doc: str
    integer: bool = False
    limits: tuple[float, float] | None = None
    per_period: bool = False
    why: str = ""

    def range_for(self, control_period_s: float) -> tuple[float, float] | None:
        """The range with the core's ``control_period_s`` (s): ``limits``, or for a count
        ``per_period`` whole samples in ``limits`` seconds (at least 1)."""
        if self.limits is None or not self.per_period:
            return self.limits
        low, high = self.limits
        return (max(1.0, float(math.ceil(low / control_period_s - 1e-9))),
                max(1.0, float(math.floor(high / control_period_s + 1e-9))))


@dataclass(frozen=True, slots=True)
class BuildContext:
    """What a builder gets: the vehicle, its table and prebuilt laws, the core's
    configuration and actuator model, and the entry's own settings (``None`` without)."""

    airframe: Airframe
    table: MixerTable
    config: CoreSettings
    laws: LawBank
    actuators: ActuatorModel
    settings: BaseModel | None


#: A builder: the detector and the allocation strategy it flies with.
Builder = Callable[[BuildContext], tuple[Detector, AllocationStrategy]]


@dataclass(frozen=True, slots=True)
class DetectorEntry:
    """One detector (module docstring). ``simulation_only`` says why the daemon cannot fly
    it (``None``: it can); ``airframe_check`` raises ValueError naming the property of the
    layout it needs and the airframe lacks (``None``: it takes any layout)."""

    name: str
    summary: str
    build: Builder
    settings: SettingsSection | None = None
    gcs_params: tuple[GcsParam, ...] = ()
    simulation_only: str | None = None
    airframe_check: Callable[[Airframe], None] | None = None


def _status(table: MixerTable, failed: tuple[int, ...]) -> str:
    """A failed set's table status (``uncontrollable`` if the table has no entry)."""
    try:
        return str(table.entry(failed).status)
    except MixersError:
        return str(TableStatus.UNCONTROLLABLE)


#: The failed sets a pair decision of the octo detector's loss fit may reach: those the table
#: flies with roll and pitch control (yaw let go or not). An arm or worse is how a single
#: loss with a model error (a coasting rotor) would look: never a pair decision.
_DECIDABLE = frozenset({TableStatus.CONTROLLABLE, TableStatus.YAW_SACRIFICED})


def _table_allocation(ctx: BuildContext) -> AllocationStrategy:
    relief = None
    if ctx.config.partner_relief:
        sets = [e.failed for e in ctx.table if e.status in _DECIDABLE]
        relief = PartnerRelief(ctx.airframe, sets, ctx.config.partner_relief_fraction)
    return TableAllocation(ctx.airframe, ctx.laws, ctx.actuators.partner_of, relief)


def _build_octo(ctx: BuildContext) -> tuple[Detector, AllocationStrategy]:
    from ftc_service.control.detectors.octo import OctoDetector

    cfg, table = ctx.config, ctx.table
    det = OctoDetector(ctx.airframe, ctx.actuators, cfg.observer, cfg.isolation, cfg.esc, cfg.use_esc,
                       cfg.control_period_s,
                       decidable=lambda failed: _status(table, failed) in _DECIDABLE,
                       yaw_free=lambda failed: _status(table, failed) == TableStatus.YAW_SACRIFICED)
    return det, _table_allocation(ctx)


def _check_octo(airframe: Airframe) -> None:
    """The octo detector's isolation tells rotors apart by their roll and pitch deficit, and
    the two rotors of a coaxial pair by the yaw sign (:func:`ftc_service.control.isolation.arm_directions`)."""
    from ftc_service.control.isolation import arm_directions

    arm_directions(airframe)


def _build_px4(ctx: BuildContext) -> tuple[Detector, AllocationStrategy]:
    from ftc_service.control.allocation_baselines import Px4Allocation
    from ftc_service.control.detectors.px4 import Px4Detector

    assert isinstance(ctx.settings, Px4Config)
    return Px4Detector(ctx.airframe.n_motors, ctx.settings), Px4Allocation(ctx.airframe, ctx.laws)


def _build_ardupilot(ctx: BuildContext) -> tuple[Detector, AllocationStrategy]:
    from ftc_service.control.allocation_baselines import ArduPilotMixer
    from ftc_service.control.detectors.ardupilot import ArduPilotDetector

    assert isinstance(ctx.settings, ArduPilotConfig)
    mixer = ArduPilotMixer(ctx.airframe, ctx.laws, ctx.settings, ctx.config.control_period_s)
    return ArduPilotDetector(mixer), mixer


def _build_none(ctx: BuildContext) -> tuple[Detector, AllocationStrategy]:
    from ftc_service.control.detectors.simple import NoDetector

    return NoDetector(), _table_allocation(ctx)


def _build_oracle(ctx: BuildContext) -> tuple[Detector, AllocationStrategy]:
    from ftc_service.control.detectors.simple import OracleDetector

    return OracleDetector(), _table_allocation(ctx)


_OCTO_PARAMS = (
    GcsParam("FTC_ISO_HOLDOFF", "isolation", "holdoff_s", "no observer detection after a switch (s)",
             why="the field's own bounds: at most 2 s blind after a switch (the loss fit watches meanwhile)"),
    GcsParam("FTC_ISO_TMO", "isolation", "isolation_timeout_s", "a detection with no arm is cleared after (s)",
             limits=(0.05, 2.0), why="at least the arm filter's few periods; at most the field's 2 s"),
    GcsParam("FTC_ISO_RP_THR", "isolation", "rate_threshold_rad_s[0,1]", "roll/pitch rate residual threshold (rad/s)",
             limits=(0.05, 5.0), why="above the gyro noise (SITL: 0.028 rad/s); a roll or pitch rate residual "
             "beyond 5 rad/s comes only after the vehicle has tipped over"),
    GcsParam("FTC_ISO_YAW_THR", "isolation", "rate_threshold_rad_s[2]", "yaw rate residual threshold (rad/s)",
             limits=(0.05, 10.0), why="above the gyro noise; at most the field's 10 rad/s: the yaw residual of a lost "
             "rotor stays far below it"),
    GcsParam("FTC_ISO_PERSIST", "isolation", "persistence_samples", "samples over threshold needed", integer=True,
             limits=(0.0, 1.0), per_period=True, why="one sample to one second of control periods (200 at 200 Hz)"),
    GcsParam("FTC_ESC_REL_TOL", "esc", "rel_tolerance", "ESC channel: failed below (1 - this) x the model",
             limits=(0.05, 0.9), why="above the rpm noise and the motor lag's error; at 0.9 only a rotor at a tenth "
             "of its modelled speed is failed"),
    GcsParam("FTC_ESC_SAMPLES", "esc", "samples", "ESC channel: consecutive samples needed", integer=True,
             limits=(0.0, 1.0), per_period=True, why="one sample to one second of control periods: at most one ESC "
             "sample counts per period"),
)

#: The entries by name, in the order reports and docs list them.
_ENTRIES: dict[str, DetectorEntry] = {e.name: e for e in (
    DetectorEntry("octo", "observer + sign table + ESC rpm; the offline table's laws, stuck rotors flown around",
                  _build_octo, gcs_params=_OCTO_PARAMS, airframe_check=_check_octo),
    DetectorEntry("px4", "ESC current against command (PX4's failure detector); pseudo-inverse, first failed "
                  "motor removed", _build_px4,
                  SettingsSection("px4", Px4Config, "the px4 baseline's failure detector parameters")),
    DetectorEntry("ardupilot", "\"motor lost\" on the mixer's outputs; ArduPilot's matrix mixer, thrust boost, "
                  "never changes", _build_ardupilot,
                  SettingsSection("ardupilot", ArduPilotConfig, "the ardupilot baseline's mixer and motor-loss check")),
    DetectorEntry("none", "nothing; the nominal (fault-free) table law", _build_none),
    DetectorEntry("oracle", "the true faults, told by the harness; the offline table's laws (as octo)", _build_oracle,
                  simulation_only="needs the simulation's truth"),
)}


def check_airframe(name: str, airframe: Airframe) -> None:
    """Refuse, at start, a detector on an airframe that lacks what it needs.

    Raises
    ------
    ValueError
        ``detector NAME cannot fly airframe A: ...`` naming the missing property, or an
        unknown detector name.
    """
    check = entry(name).airframe_check
    if check is None:
        return
    try:
        check(airframe)
    except ValueError as err:
        raise ValueError(f"detector {name} cannot fly airframe {airframe.name}: {err}") from None


def entries() -> tuple[DetectorEntry, ...]:
    """Every entry, in order."""
    return tuple(_ENTRIES.values())


def names(*, daemon: bool = False) -> tuple[str, ...]:
    """The detectors' names, in order; ``daemon=True``: only those the daemon can fly."""
    return tuple(n for n, e in _ENTRIES.items() if not (daemon and e.simulation_only))


def entry(name: str) -> DetectorEntry:
    """The entry of ``name``.

    Raises
    ------
    ValueError
        No detector has that name.
    """
    try:
        return _ENTRIES[name]
    except KeyError:
        raise ValueError(f"unknown detector {name!r}; choose one of {', '.join(_ENTRIES)}") from None


def register(new: DetectorEntry) -> None:
    """Add ``new`` after the shipped entries (ValueError if its name is taken).

    :class:`~ftc_service.control.core.CoreConfig` takes an entry's settings section when
    it is first imported: register an entry with settings before that.
    """
    if new.name in _ENTRIES:
        raise ValueError(f"a detector named {new.name!r} is registered already")
    _ENTRIES[new.name] = new


def unregister(name: str) -> None:
    """Remove the entry of ``name`` (a test's toy detector)."""
    entry(name)
    del _ENTRIES[name]
