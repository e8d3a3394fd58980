"""ArduPilot's built-in frame tables, as data, and the motor numbering they imply.

ArduPilot's ``AP_MotorsMatrix::setup_motors`` adds each motor of a frame with an arm angle
(degrees clockwise from the nose, the same sense as octo-ftc's ``arm_angle_deg``: +x
forward towards +y right) and a yaw factor (+1 CCW, -1 CW rotor seen from above, the sign
of octo-ftc's ``spin``). Matching those to an airframe's arms and spins gives the motor
order an airframe file declares in its ``[ardupilot]`` section; :func:`derive_motor_order`
re-derives it so a wrong file is caught.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mixers.airframe import Airframe

__all__ = ["ArdupilotMotor", "FRAMES", "derive_motor_order"]


@dataclass(frozen=True)
class ArdupilotMotor:
    """One motor of an ArduPilot frame table: its arm angle, yaw factor and test order."""

    angle_deg: float
    yaw_factor: int
    testing_order: int


#: (FRAME_CLASS, FRAME_TYPE) -> motors 1..n in ArduPilot's order (AP_MotorsMatrix.cpp,
#: ArduPilot 4.5, setup_*_matrix with MOTOR_FRAME_TYPE_X = 1: MOTOR_FRAME_QUAD = 1,
#: MOTOR_FRAME_HEXA = 2, MOTOR_FRAME_OCTA = 3, MOTOR_FRAME_OCTAQUAD = 4).
FRAMES: dict[tuple[int, int], tuple[ArdupilotMotor, ...]] = {
    (1, 1): (
        ArdupilotMotor(45.0, 1, 1), ArdupilotMotor(-135.0, 1, 3),
        ArdupilotMotor(-45.0, -1, 4), ArdupilotMotor(135.0, -1, 2),
    ),
    (2, 1): (
        ArdupilotMotor(90.0, -1, 2), ArdupilotMotor(-90.0, 1, 5),
        ArdupilotMotor(-30.0, -1, 6), ArdupilotMotor(150.0, 1, 3),
        ArdupilotMotor(30.0, 1, 1), ArdupilotMotor(-150.0, -1, 4),
    ),
    (3, 1): (
        ArdupilotMotor(22.5, -1, 1), ArdupilotMotor(-157.5, -1, 5),
        ArdupilotMotor(67.5, 1, 2), ArdupilotMotor(157.5, 1, 4),
        ArdupilotMotor(-22.5, 1, 8), ArdupilotMotor(-112.5, 1, 6),
        ArdupilotMotor(-67.5, -1, 7), ArdupilotMotor(112.5, -1, 3),
    ),
    (4, 1): (
        ArdupilotMotor(45.0, 1, 1), ArdupilotMotor(-45.0, -1, 7),
        ArdupilotMotor(-135.0, 1, 5), ArdupilotMotor(135.0, -1, 3),
        ArdupilotMotor(-45.0, 1, 8), ArdupilotMotor(45.0, -1, 2),
        ArdupilotMotor(135.0, 1, 4), ArdupilotMotor(-135.0, -1, 6),
    ),
}


def _same_angle(a_deg: float, b_deg: float) -> bool:
    return math.isclose(math.remainder(a_deg - b_deg, 360.0), 0.0, abs_tol=1e-6)


def derive_motor_order(airframe: Airframe, frame_class: int, frame_type: int) -> tuple[int, ...]:
    """The airframe motor each of ArduPilot's motors 1..n drives, from geometry and spin.

    Raises
    ------
    ValueError
        If ArduPilot's table for this frame is not known here, or an ArduPilot motor has
        no airframe motor (or more than one) on its arm with its spin.
    """
    table = FRAMES.get((frame_class, frame_type))
    if table is None:
        raise ValueError(f"no ArduPilot frame table for FRAME_CLASS {frame_class}, FRAME_TYPE "
                         f"{frame_type}; known: {sorted(FRAMES)}")
    if len(table) != len(airframe.motors):
        raise ValueError(f"ArduPilot frame {frame_class}/{frame_type} has {len(table)} motors, "
                         f"airframe {airframe.name} has {len(airframe.motors)}")
    order = []
    angles = [math.degrees(math.atan2(y, x)) for x, y, _ in airframe.positions_m.tolist()]
    for k, ap in enumerate(table, start=1):
        hits = [m.number for m, angle in zip(airframe.motors, angles)
                if _same_angle(angle, ap.angle_deg) and m.spin == ap.yaw_factor]
        if len(hits) != 1:
            raise ValueError(f"ArduPilot motor {k} (arm {ap.angle_deg:g} deg, yaw factor "
                             f"{ap.yaw_factor:+d}) matches airframe motors {hits}, needs one")
        order.append(hits[0])
    return tuple(order)
