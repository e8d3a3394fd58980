"""The factor tables of the Lua mixer: ArduPilot's motor factors for nominal and for every
failed set ArduPilot can fly, derived from the offline table's laws (docs/ardupilot.md,
"The factor derivation").

ArduPilot's matrix mixer (``AP_MotorsMatrix::output_armed_stabilizing``) turns the attitude
controller's demands ``d = (roll, pitch, yaw, throttle)`` into each motor's thrust fraction
``out = F d`` (before its clipping and saturation handling), ``F`` (n x 4) the factor table,
and the thrust curve turns ``out`` into thrust ``T = max_thrust_n * out``
(:mod:`mixers.ardupilot.curve`). The wrench per unit of each demand is therefore
``W = B F`` (per newton of ``max_thrust_n``), ``B`` the effectiveness matrix of
:mod:`mixers.effectiveness` with its columns in ArduPilot's motor order.

- Nominal: FRAME_CLASS 4's own factors (roll ``cos(angle + 90 deg)``, pitch ``cos(angle)``,
  yaw the frame's +1 / -1, then ``normalise_rpy_factors``: each of roll, pitch and yaw scaled
  to max ``|.| = 0.5``; throttle 1), so class 17 with them flies exactly like class 4.
- A failed set keeps the nominal wrench per unit demand, ``B_f F_f = B_nom F_nom``, with its
  failed motors' factors exactly 0 and no renormalising (which would change the loop gain):
  the roll, pitch and yaw columns are the table law's inverse ``M`` applied to the nominal
  wrench of that column; the throttle column is the law's hover point ``u0`` scaled to the
  nominal thrust per unit throttle (non-negative, as ArduPilot needs: a throttle factor is
  never clipped by the mixer, so a negative one would pull thrust down as throttle rises),
  with the round-off corrected through ``M``.
- ``yaw_sacrificed`` sets are exported: their law holds thrust, roll and pitch, so those
  three rows are matched; the yaw column is all zero (ArduPilot's yaw demand then moves no
  motor, and its saturated yaw loop cannot take roll and pitch range through the mixer's
  common ``rpy_scale``), and the yaw torque the hover point leaves is documented, not matched.
- ``equilibrium_only`` and ``uncontrollable`` sets have no law and are not exported; the
  script refuses them and keeps its last good set.

Masks use ArduPilot's numbering (bit k-1 = ArduPilot motor k); ``failed`` tuples the
airframe's (docs/ardupilot.md, "Numbering").
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from mixers.airframe import Airframe
from mixers.ardupilot.frames import FRAMES, derive_motor_order
from mixers.arrays import FloatArray
from mixers.effectiveness import effectiveness_matrix
from mixers.errors import TableError
from mixers.faultset import validate_fault_set
from mixers.table import MixerLaw, MixerTable, TableStatus, default_table

__all__ = [
    "COLUMNS", "FACTOR_SLOTS", "FactorExport", "FactorSet", "ardupilot_mask", "export_factors",
    "exported_sets", "failed_from_mask", "failed_of", "mask_of", "moments", "nominal_factors",
]

#: Column order of every factor array here: ArduPilot's demand axes.
COLUMNS = ("roll", "pitch", "yaw", "throttle")
#: AP_MOTORS_MAX_NUM_MOTORS: the slots of ArduPilot's factor table (unused ones are 0).
FACTOR_SLOTS = 12
#: Residual allowed between a failed set's wrench per unit demand and the nominal one
#: (per newton of max thrust; the tests hold every matched row to it).
MATCH_TOL = 1e-9
_CLEAN = 1e-12  # |factor| below this is written as 0 (no -0.0, no 1e-17 noise in the script)
_DIGITS = 12    # significant digits of an exported factor (the table keeps 12)


@dataclass(frozen=True)
class FactorSet:
    """The factor table of one set of failed motors, in ArduPilot's motor order.

    Attributes
    ----------
    mask : failed set in ArduPilot numbering (bit k-1 = ArduPilot motor k); 0 = nominal.
    failed : the same set in the airframe's numbering, sorted.
    status : the offline table's status of the set (``controllable`` or ``yaw_sacrificed``).
    factors : (n, 4) columns roll, pitch, yaw, throttle; row k-1 = ArduPilot motor k.
    yaw_held : False for ``yaw_sacrificed`` sets: their yaw row is not matched and their
        yaw column is zero.
    """

    mask: int
    failed: tuple[int, ...]
    status: TableStatus
    factors: FloatArray
    yaw_held: bool


@dataclass(frozen=True)
class FactorExport:
    """Everything the Lua script carries: the airframe, its numbering and every set.

    Attributes
    ----------
    airframe_name, airframe_hash : the airframe the tables were derived for.
    frame_class, frame_type : the ArduPilot frame whose factors are the nominal table.
    motor_order : airframe motor driven by ArduPilot motor k (index k-1).
    testing_order : the frame's motor-test order of ArduPilot motor k (index k-1).
    sets : every exported set, nominal first, then by mask.
    """

    airframe_name: str
    airframe_hash: str
    frame_class: int
    frame_type: int
    motor_order: tuple[int, ...]
    testing_order: tuple[int, ...]
    sets: tuple[FactorSet, ...]

    def canonical_json(self) -> str:
        """The exported content as canonical JSON text (what :attr:`sha256` hashes)."""
        doc = {"airframe": self.airframe_name, "airframe_hash": self.airframe_hash,
               "frame": [self.frame_class, self.frame_type], "motor_order": list(self.motor_order),
               "testing_order": list(self.testing_order),
               "sets": [[s.mask, s.status.value, [[float(x) for x in row] for row in s.factors]]
                        for s in self.sets]}
        return json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False)

    @property
    def sha256(self) -> str:
        """Hex SHA-256 of :meth:`canonical_json`: the hash the script and its files carry."""
        return hashlib.sha256(self.canonical_json().encode()).hexdigest()

    @property
    def hash24(self) -> int:
        """The first 6 hex digits of :attr:`sha256` as an integer (FTC_HASH; exact in a float)."""
        return int(self.sha256[:6], 16)

    def by_mask(self) -> dict[int, FactorSet]:
        """The sets keyed by their mask."""
        return {s.mask: s for s in self.sets}


def _frame(airframe: Airframe) -> tuple[int, int, tuple[int, ...]]:
    ap = airframe.ardupilot
    if ap is None:
        raise TableError(f"airframe {airframe.name!r} has no [ardupilot] section; the Lua mixer "
                         "needs its FRAME_CLASS, FRAME_TYPE and motor_order")
    derived = derive_motor_order(airframe, ap.frame_class, ap.frame_type)
    if derived != tuple(ap.motor_order):
        raise TableError(f"airframe {airframe.name!r}: ardupilot.motor_order {list(ap.motor_order)} "
                         f"does not follow from the geometry (expected {list(derived)})")
    return ap.frame_class, ap.frame_type, tuple(ap.motor_order)


def mask_of(failed_airframe_motors: Iterable[int], motor_order: Sequence[int]) -> int:
    """The request mask of a failed set, given the motor order: bit k-1 set when ArduPilot
    motor k drives a failed airframe motor (motors not in the order are ignored)."""
    dead = set(failed_airframe_motors)
    return sum(1 << k for k, motor in enumerate(motor_order) if motor in dead)


def failed_of(mask: int, motor_order: Sequence[int]) -> tuple[int, ...]:
    """The airframe motors (sorted) a mask names, given the motor order; bits beyond the
    order's motors are ignored. The inverse of :func:`mask_of`."""
    return tuple(sorted(motor for k, motor in enumerate(motor_order) if mask >> k & 1))


def ardupilot_mask(failed_airframe_motors: Iterable[int], airframe: Airframe) -> int:
    """The request mask (ArduPilot numbering) of a failed set in the airframe's numbering."""
    return mask_of(validate_fault_set(failed_airframe_motors, airframe.n_motors), _frame(airframe)[2])


def failed_from_mask(mask: int, airframe: Airframe) -> tuple[int, ...]:
    """The failed set (airframe numbering, sorted) a request mask names; inverse of
    :func:`ardupilot_mask`.

    Raises
    ------
    ValueError
        If ``mask`` is not an integer in [0, 2^n).
    """
    order = _frame(airframe)[2]
    if isinstance(mask, bool) or not isinstance(mask, int) or not 0 <= mask < 1 << len(order):
        raise ValueError(f"mixer mask must be an integer in [0, {1 << len(order)}), got {mask!r}")
    return failed_of(mask, order)


def nominal_factors(airframe: Airframe) -> FloatArray:
    """FRAME_CLASS / FRAME_TYPE's own normalised factors, (n, 4), ArduPilot motor order.

    ``AP_MotorsMatrix::add_motor``: roll ``cos(angle + 90 deg)``, pitch ``cos(angle)``, yaw the
    frame's +1 (CCW) / -1 (CW), throttle 1; ``normalise_rpy_factors`` then scales roll, pitch
    and yaw each to max ``|.| = 0.5`` (throttle to max 1). Rounded to 12 decimals, so
    the octa-quad X gets its exact +/-0.5 (ArduPilot's float32 arithmetic differs from them
    by at most one float32 rounding, about 3e-8).
    """
    frame_class, frame_type, _ = _frame(airframe)
    motors = FRAMES[(frame_class, frame_type)]
    raw = np.array([[math.cos(math.radians(m.angle_deg + 90.0)), math.cos(math.radians(m.angle_deg)),
                     float(m.yaw_factor), 1.0] for m in motors])
    for c in range(3):
        peak = float(np.abs(raw[:, c]).max())
        if peak > 0.0:
            raw[:, c] = 0.5 * raw[:, c] / peak
    raw[:, 3] = np.maximum(raw[:, 3], 0.0) / float(raw[:, 3].max())
    return np.asarray(np.round(raw, 12) + 0.0, dtype=float)


def _effectiveness_ap(airframe: Airframe, failed: Iterable[int], order: tuple[int, ...]) -> FloatArray:
    """B (4, n) of a failed set with its columns in ArduPilot's motor order."""
    return effectiveness_matrix(airframe, failed)[:, [m - 1 for m in order]]


def moments(airframe: Airframe, failed_airframe_motors: Iterable[int], factors: FloatArray) -> FloatArray:
    """Wrench per unit demand ``B_f F`` (4 x 4: rows thrust, roll, pitch, yaw; columns
    :data:`COLUMNS`), per newton of max rotor thrust, of a factor table in ArduPilot order."""
    order = _frame(airframe)[2]
    return np.asarray(_effectiveness_ap(airframe, failed_airframe_motors, order) @ factors)


def _clean(f: FloatArray) -> FloatArray:
    """Round to 12 significant digits (the table's; ArduPilot keeps 7 in its float32
    table anyway), write |f| < 1e-12 as 0 (no -0.0, no round-off noise in the script)."""
    rounded = np.vectorize(lambda x: float(f"{x:.{_DIGITS}g}"), otypes=[float])(f)
    return np.where(np.abs(rounded) < _CLEAN, 0.0, rounded) + 0.0


def _set_factors(airframe: Airframe, failed: tuple[int, ...], law: MixerLaw, yaw_held: bool,
                 target: FloatArray) -> FloatArray:
    """The (n, 4) factors of one failed set that reproduce ``target`` (= B_nom F_nom)."""
    order = _frame(airframe)[2]
    rows = [m - 1 for m in order]
    B = _effectiveness_ap(airframe, failed, order)
    M = law.M[rows]                       # (n, 4) or (n, 3): thrust, roll, pitch[, yaw]
    held = 4 if yaw_held else 3           # wrench rows the law matches
    F = np.zeros((len(order), 4))
    for c in range(3):                    # roll, pitch, yaw demand columns
        if c == 2 and not yaw_held:
            continue                      # yaw sacrificed: the yaw column stays 0
        F[:, c] = M @ target[:held, c]
    u0 = law.u0_n[rows]
    throttle = u0 * (target[0, 3] / float(B[0] @ u0))
    F[:, 3] = throttle + M @ (target[:held, 3] - B[:held] @ throttle)
    dead = [k for k, m in enumerate(order) if m in failed]
    if np.abs(F[dead]).max(initial=0.0) > MATCH_TOL:
        raise TableError(f"fault set {list(failed)}: a failed motor got a non-zero factor")
    F[dead] = 0.0
    F = _clean(F)
    if (F[:, 3] < 0.0).any():
        raise TableError(f"fault set {list(failed)}: negative throttle factor {F[:, 3].min():.3g}")
    residual = np.abs(B[:held] @ F - target[:held])
    if not yaw_held:
        residual[:, 2] = 0.0              # the yaw column is not matched
    if residual.max() > MATCH_TOL:
        raise TableError(f"fault set {list(failed)}: factors miss the nominal wrench by "
                         f"{residual.max():.3g}")
    return F


def _export(airframe: Airframe, table: MixerTable) -> FactorExport:
    frame_class, frame_type, order = _frame(airframe)
    table.check_airframe(airframe)
    nominal = nominal_factors(airframe)
    target = moments(airframe, (), nominal)
    sets = []
    for entry in table:
        if entry.law is None or entry.status not in (TableStatus.CONTROLLABLE, TableStatus.YAW_SACRIFICED):
            continue
        yaw_held = entry.status == TableStatus.CONTROLLABLE
        F = nominal if not entry.failed else _set_factors(airframe, entry.failed, entry.law, yaw_held, target)
        F.setflags(write=False)
        sets.append(FactorSet(ardupilot_mask(entry.failed, airframe), entry.failed, entry.status, F, yaw_held))
    sets.sort(key=lambda s: s.mask)
    if not sets or sets[0].mask != 0:
        raise TableError(f"mixer table of {airframe.name!r} has no controllable nominal entry")
    testing = tuple(m.testing_order for m in FRAMES[(frame_class, frame_type)])
    return FactorExport(airframe.name, airframe.content_hash, frame_class, frame_type, order,
                        testing, tuple(sets))


@lru_cache(maxsize=8)
def _default_export(airframe: Airframe) -> FactorExport:
    return _export(airframe, default_table(airframe))


def export_factors(airframe: Airframe, table: MixerTable | None = None) -> FactorExport:
    """The factor tables of ``airframe`` (its shipped table unless ``table`` is given).

    Raises
    ------
    TableError
        If the airframe has no ``[ardupilot]`` section, its motor order does not follow from
        the geometry, the table belongs to another airframe, or a set's factors cannot
        meet the rules above (a failed motor's factor, a negative throttle factor, a
        residual over :data:`MATCH_TOL`).
    """
    return _default_export(airframe) if table is None else _export(airframe, table)


def exported_sets(airframe: Airframe) -> tuple[int, ...]:
    """The masks (ArduPilot numbering, ascending; 0 = nominal) the exported script knows."""
    return tuple(s.mask for s in export_factors(airframe).sets)

