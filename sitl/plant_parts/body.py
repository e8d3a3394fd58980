"""The vehicle as a rigid body: its physical parameters, its state, and how a span of
simulated time splits into integration steps."""

from __future__ import annotations

__all__ = ["RigidBody"]

import math

import numpy as np
from numpy.typing import ArrayLike

from mixers.airframe import Airframe
from sitl import physics as ph
from sitl.plant_parts.block import PlantBlock
from sitl.plant_parts.config import PlantConfig


class RigidBody:
    """The parameters (``block.prm``) and the state (``block.x``, level at rest at first)."""

    def __init__(self, block: PlantBlock, af: Airframe, cfg: PlantConfig) -> None:
        prm = block.prm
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
        self.prm = prm
        self.x = block.x
        self.x[6] = 1.0
        self.h_s = block.mem[block.layout.h] = cfg.integration_step_s

    def steps_of(self, dt: float) -> tuple[int, float]:
        """(whole integration steps, remainder in s) of ``dt`` seconds."""
        n = int(math.floor(dt / self.h_s + 1e-9))
        return n, dt - n * self.h_s

    def lockstep_steps(self, dt_s: float) -> tuple[int, int, float]:
        """(nanoseconds, whole integration steps, rest in s) of a step of ``dt_s``, as advance and _integrate split it."""
        step_ns = max(1, round(dt_s * 1e9))
        dt = step_ns * 1e-9
        n = int(math.floor(dt / self.h_s + 1e-9))
        return step_ns, n, dt - n * self.h_s

    def place(self, pos_ned_m: ArrayLike, euler_rad: ArrayLike, vel_ned_m_s: ArrayLike, rates_rad_s: ArrayLike,
              omega_rad_s: ArrayLike | None) -> None:
        """Set the state (the rotor speeds too if ``omega_rad_s`` is given, clipped to their range)."""
        self.x[0:3] = np.asarray(pos_ned_m, dtype=float)
        self.x[3:6] = np.asarray(vel_ned_m_s, dtype=float)
        self.x[6:10] = ph.euler_to_quat(*np.asarray(euler_rad, dtype=float))
        self.x[10:13] = np.asarray(rates_rad_s, dtype=float)
        if omega_rad_s is not None:
            self.x[ph.N_BODY:] = np.clip(np.asarray(omega_rad_s, dtype=float), 0.0, self.prm[ph.P_WMAX])

    def tilt_deg(self) -> float:
        qx = self.x.item(7)
        qy = self.x.item(8)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        return math.degrees(math.acos(max(-1.0, min(1.0, r22))))

    def position_rounded(self) -> list[float]:
        """The position (m) to the millimetre, as truth records give it."""
        return [round(float(v), 3) for v in self.x[0:3]]
