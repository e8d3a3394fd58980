"""The motors: the held command, which motors are cut, each motor's fault gain and mode,
and where on the airframe each rotor pushes (the geometry the physics reads)."""

from __future__ import annotations

__all__ = ["Motors"]

import math

import numpy as np
from numpy.typing import ArrayLike

from mixers.airframe import Airframe
from mixers.effectiveness import moment_signs
from sitl import physics as ph
from sitl.errors import PlantError
from sitl.plant_parts.block import PlantBlock


class Motors:
    """The airframe's motors: command in ``block.held``, speeds targets, gains and modes in ``block.mot``."""

    def __init__(self, block: PlantBlock, af: Airframe) -> None:
        signs = moment_signs(af)
        partner = af.partners
        self.n = n = af.n_motors
        geo = np.zeros((4, n))
        geo[0] = signs[0] * af.moment_arm_m
        geo[1] = signs[1] * af.moment_arm_m
        geo[2] = signs[2]
        geo[3] = [partner[k] - 1 for k in range(1, n + 1)]
        self.geo = block.geo
        self.geo[:] = geo.ravel()
        self.mot = block.mot
        self.mot[n:2 * n] = 1.0
        self.held = block.held
        self.cut = block.cut
        self.speed_per_sqrt_c = block.mem[block.layout.speed_per_sqrt_c] = math.sqrt(af.max_thrust_n / af.thrust_coefficient)

    def set_command(self, controls: ArrayLike) -> None:
        """Hold the normalised thrusts ``controls`` (n,) in [0, 1] (clipped; NaN -> 0)."""
        c = np.asarray(controls, dtype=float)
        if c.shape != (self.n,):
            c = c.reshape(-1)
            if c.shape != (self.n,):
                raise PlantError(f"a command needs {self.n} values, got {c.size}")
        ph.motor_targets(c, self.held, self.cut, self.speed_per_sqrt_c, self.mot)

    def set_fault(self, i: int, gain: float, mode: float) -> None:
        """Motor ``i`` (0-based) gives ``gain`` of its thrust and drag torque and follows ``mode`` (sitl.physics MODE_*)."""
        self.mot[self.n + i] = gain
        self.mot[2 * self.n + i] = mode

    def retarget(self, released: bool, faults: dict[int, tuple[str, float]]) -> None:
        """Recompute which motors are cut (switched off; all under a released parachute) and the speeds."""
        for i in range(self.n):
            fault = faults.get(i + 1)
            self.cut[i] = 1.0 if released or (fault is not None and fault[0] == "off") else 0.0
        ph.motor_targets(self.held, self.held, self.cut, self.speed_per_sqrt_c, self.mot)
