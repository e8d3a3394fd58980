"""The plant's one block of memory: every array the compiled physics and sensor code read,
laid out as :func:`sitl.sensors.lockstep_readings` reads it (one argument for all of them).
"""

from __future__ import annotations

__all__ = ["PlantBlock"]

import numpy as np

from sitl import physics as ph
from sitl import sensors as sn


# speed: part of Plant.lockstep's 10-13 % of ftc simulate, bench 2026-12-23
class PlantBlock:
    """The block (:attr:`mem`) and its named slices (views: writing one writes the block).

    Each part of the plant fills and keeps the slices it owns; benches and tests read
    them through ``Plant.block``.
    """

    def __init__(self) -> None:
        self.mem = mem = np.zeros(sn.M_SIZE)
        self.prm = mem[sn.M_PRM:sn.M_PRM + ph.N_PARAMS]                 # physical parameters (sitl.physics P_*)
        self.geo = mem[sn.M_GEO:sn.M_GEO + 4 * ph.N_MOTORS]             # rotor geometry: roll, pitch, yaw signs, partner
        self.x = mem[sn.M_X:sn.M_X + ph.N_STATE]                        # the state (sitl.physics)
        self.mot = mem[sn.M_MOT:sn.M_MOT + 3 * ph.N_MOTORS]             # commanded speeds, gains, modes
        self.work = mem[sn.M_WORK:sn.M_WORK + 5 * ph.N_STATE].reshape(5, ph.N_STATE)   # RK4 scratch
        self.d = mem[sn.M_D:sn.M_D + ph.N_STATE]                        # derivative scratch
        self.row = mem[sn.M_ROW:sn.M_ROW + 13 + 2 * ph.N_MOTORS]   # one state_row: t, 12 body values, speeds, thrusts
        self.held = mem[sn.M_HELD:sn.M_HELD + ph.N_MOTORS]             # the held normalised command
        self.cut = mem[sn.M_CUT:sn.M_CUT + ph.N_MOTORS]   # 1.0 where the motor's command is forced to 0
        self.air = mem[sn.M_AIR:sn.M_AIR + 3]        # the wind the body sees (steady + gust), m/s
        self.levels = mem[sn.M_LEVELS:sn.M_LEVELS + sn.N_LEVELS]       # noise levels (sitl.sensors S_*)
