"""Airframe description: the vehicle's parameters, loaded from TOML and validated.

The shipped airframes live in ``mixers/airframes/*.toml``; :func:`load_airframe`
accepts either one of their names or a path to a file of the same form. Every
derived quantity the rest of the project needs (hover thrust, thrust cap, the
moment arm L of equation (6)) is a property here, so it is computed in one place.
"""

from __future__ import annotations

import hashlib
import math
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator,
                      model_validator)

from mixers.errors import AirframeError
from mixers.resources import format_validation_error, read_named_toml, shipped_names

__all__ = [
    "Airframe", "ArdupilotFrame", "Body", "Coaxial", "Motor", "Rotor", "load_airframe",
    "parse_airframe", "shipped_airframes", "N_MOTORS",
]

N_MOTORS = 8

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Body(_Strict):
    """Rigid-body parameters (Table V) and the plant's drag assumptions."""

    mass_kg: PositiveFloat
    arm_length_m: PositiveFloat
    inertia_kg_m2: tuple[PositiveFloat, PositiveFloat, PositiveFloat]
    gravity_m_s2: PositiveFloat = 9.81
    drag_linear_n_s_m: tuple[NonNegFloat, NonNegFloat, NonNegFloat] = (0.0, 0.0, 0.0)
    drag_angular_nm_s_rad: tuple[NonNegFloat, NonNegFloat, NonNegFloat] = (0.0, 0.0, 0.0)


class Rotor(_Strict):
    """Rotor and motor parameters shared by all eight motors."""

    kf_n_s2: PositiveFloat
    kt_nm_s2: PositiveFloat
    shape_factor: PositiveFloat = 1.0
    inertia_kg_m2: NonNegFloat = 4.0e-5
    time_constant_s: PositiveFloat = 0.03
    max_thrust_ratio: Annotated[float, Field(gt=1.0)] = 2.5
    min_thrust_ratio: NonNegFloat = 0.0

    @field_validator("min_thrust_ratio")
    @classmethod
    def _min_below_max(cls, value: float, info: ValidationInfo) -> float:
        top = info.data.get("max_thrust_ratio")
        if top is not None and value >= top:
            raise ValueError(f"must be below max_thrust_ratio ({top:g}), got {value:g}")
        return value


class Coaxial(_Strict):
    """Coaxial efficiency alpha_ij of equation (8), by how many rotors of the pair spin."""

    efficiency_both: Annotated[float, Field(gt=0, le=1)] = 1.0
    efficiency_single: Annotated[float, Field(gt=0, le=1)] = 1.0


class Motor(_Strict):
    """One motor: its number (1-8), coaxial pair, arm direction, spin and level."""

    number: Annotated[int, Field(ge=1, le=N_MOTORS)]
    pair: Annotated[int, Field(ge=1, le=N_MOTORS // 2)]
    arm_angle_deg: float
    spin: Literal[-1, 1]
    upper: bool

    @field_validator("spin", mode="before")
    @classmethod
    def _spin_is_unit(cls, value: object) -> object:
        if value not in (-1, 1) or isinstance(value, bool):
            raise ValueError(f"spin must be +1 or -1, got {value!r}")
        return int(value)


class ArdupilotFrame(_Strict):
    """How ArduPilot names this airframe: its FRAME_CLASS / FRAME_TYPE and motor numbering.

    ``motor_order[k - 1]`` is the airframe's motor that ArduPilot's motor ``k`` (servo
    function 33 + k - 1) drives. The order is data, checked against ArduPilot's own frame
    table by ``mixers.ardupilot.frames`` (docs/ardupilot.md).
    """

    frame_class: Annotated[int, Field(ge=1)]
    frame_type: Annotated[int, Field(ge=0)]
    motor_order: tuple[int, ...]


class Airframe(_Strict):
    """A coaxial octorotor.

    Attributes are grouped as in the TOML file: ``body``, ``rotor``, ``coaxial`` and
    the list of eight ``motors`` (sorted by number after validation).
    """

    name: str = Field(min_length=1)
    description: str = ""
    body: Body
    rotor: Rotor
    coaxial: Coaxial = Coaxial()
    motors: tuple[Motor, ...]
    ardupilot: ArdupilotFrame | None = None

    @model_validator(mode="after")
    def _check_motors(self) -> "Airframe":
        numbers = [m.number for m in self.motors]
        repeated = sorted({n for n in numbers if numbers.count(n) > 1})
        if repeated:
            raise ValueError(f"motors: motor number(s) {repeated} repeated")
        missing = sorted(set(range(1, N_MOTORS + 1)) - set(numbers))
        if missing:
            raise ValueError(f"motors: motor number(s) {missing} missing (need 1-{N_MOTORS})")
        for pair in range(1, N_MOTORS // 2 + 1):
            members = [m for m in self.motors if m.pair == pair]
            if len(members) != 2:
                raise ValueError(f"motors: pair {pair} has {len(members)} motors, needs 2")
            a, b = members
            if a.upper == b.upper:
                raise ValueError(f"motors: pair {pair} needs one upper and one lower rotor")
            if a.spin == b.spin:
                raise ValueError(f"motors: pair {pair} needs rotors of opposite spin")
            if not math.isclose(a.arm_angle_deg, b.arm_angle_deg, abs_tol=1e-9):
                raise ValueError(f"motors: pair {pair} rotors must share one arm_angle_deg")
        object.__setattr__(self, "motors", tuple(sorted(self.motors, key=lambda m: m.number)))
        if self.ardupilot is not None and sorted(self.ardupilot.motor_order) != sorted(numbers):
            raise ValueError(f"ardupilot.motor_order: must name each motor {sorted(numbers)} once, "
                             f"got {list(self.ardupilot.motor_order)}")
        return self

    # ----- derived quantities -------------------------------------------------
    @property
    def weight_n(self) -> float:
        """m g, the thrust needed to hover (N)."""
        return self.body.mass_kg * self.body.gravity_m_s2

    @property
    def moment_arm_m(self) -> float:
        """L = l sqrt(2)/2 of equation (6): lever arm of each rotor about roll and pitch (m)."""
        return self.body.arm_length_m * math.sqrt(2.0) / 2.0

    @property
    def hover_thrust_n(self) -> float:
        """Nominal hover thrust F of one rotor, all eight spinning: m g / (8 alpha_both) (N)."""
        return self.weight_n / (N_MOTORS * self.coaxial.efficiency_both)

    @property
    def max_thrust_n(self) -> float:
        """Thrust cap of one rotor (isolated-rotor thrust, N)."""
        return self.rotor.max_thrust_ratio * self.hover_thrust_n

    @property
    def min_thrust_n(self) -> float:
        """Lowest thrust of one running rotor (N)."""
        return self.rotor.min_thrust_ratio * self.hover_thrust_n

    @property
    def thrust_coefficient(self) -> float:
        """Kf S of equation (8): thrust of one isolated rotor per omega^2 (N s^2/rad^2)."""
        return self.rotor.kf_n_s2 * self.rotor.shape_factor

    @property
    def torque_per_thrust_m(self) -> float:
        """Kt / (Kf S): yaw drag torque per newton of rotor thrust (m)."""
        return self.rotor.kt_nm_s2 / self.thrust_coefficient

    @property
    def max_speed_rad_s(self) -> float:
        """Rotor speed that gives :attr:`max_thrust_n` (rad/s)."""
        return math.sqrt(self.max_thrust_n / self.thrust_coefficient)

    @property
    def hover_speed_rad_s(self) -> float:
        """Rotor speed that gives :attr:`hover_thrust_n` (rad/s)."""
        return math.sqrt(self.hover_thrust_n / self.thrust_coefficient)

    @cached_property
    def content_hash(self) -> str:
        """SHA-256 of the validated content (not of the file's text), hex.

        The ``ardupilot`` section is left out: it names the motors, it does not change the
        physics or any allocation, so the tables built before it stay valid.
        """
        return hashlib.sha256(self.model_dump_json(exclude={"ardupilot"}).encode()).hexdigest()


def shipped_airframes() -> list[str]:
    """Names of the airframes shipped with the package."""
    return shipped_names("mixers", "airframes")


def parse_airframe(data: dict[str, Any], source: str = "<data>") -> Airframe:
    """Validate a decoded TOML document; raise :class:`AirframeError` naming the field."""
    try:
        return Airframe.model_validate(data)
    except ValidationError as err:
        raise AirframeError(format_validation_error(f"airframe {source}", err)) from None


def load_airframe(name_or_path: str | Path = "coax_octo_paper") -> Airframe:
    """Load a shipped airframe by name, or any airframe TOML file by path.

    Raises
    ------
    AirframeError
        If the name is unknown, the file is missing or not TOML, or a field is invalid.
    """
    data = read_named_toml(name_or_path, "mixers", "airframes", "airframe", AirframeError)
    return parse_airframe(data, str(name_or_path))
