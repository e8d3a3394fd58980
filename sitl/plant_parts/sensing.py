"""The vehicle's sensors: the noise draws (one per time instant, a block of frames per call
of the generator) and the frame of the current instant."""

from __future__ import annotations

__all__ = ["NOISE_BLOCK", "Sensors"]

import numpy as np

from sitl import sensors as sn
from sitl.plant_parts.block import PlantBlock
from sitl.plant_parts.config import PlantConfig
from sitl.plant_parts.frames import SensorFrame, frame_of

#: sensor frames whose noise is drawn in one call of the generator
NOISE_BLOCK = 64


class Sensors:
    """Noise levels (``block.levels``), the noise drawn ahead, and the frame of the current instant."""

    def __init__(self, block: PlantBlock, cfg: PlantConfig, rng: np.random.Generator) -> None:
        self.block = block
        self.rng = rng
        self.frame: SensorFrame | None = None
        # standard normal draws for NOISE_BLOCK frames at a time, frame after frame (the same
        # numbers as one draw of N_NOISE per frame: the generator fills the block in order)
        self.noise_rows = np.zeros((NOISE_BLOCK if cfg.noise else 1, sn.N_NOISE))
        self.noise_flat = self.noise_rows.reshape(-1)
        self.noise_row = len(self.noise_rows) if cfg.noise else 0
        self.noise_on = cfg.noise
        self.voltage_v = cfg.battery_voltage_v
        self.noise_rows_n = len(self.noise_rows) if cfg.noise else -1   # row index at which to draw a block
        levels = block.levels
        levels[[sn.S_GYRO, sn.S_ATT, sn.S_POS, sn.S_VEL, sn.S_ACC, sn.S_BARO, sn.S_RPM, sn.S_CUR]] = [
            cfg.gyro_noise_rad_s, cfg.attitude_noise_rad, cfg.position_noise_m, cfg.velocity_noise_m_s,
            cfg.accel_noise_m_s2, cfg.baro_noise_m, cfg.rpm_noise_rpm, cfg.current_noise_a]
        levels[sn.S_KQ] = cfg.motor_torque_constant_nm_a

    def sense(self, t_s: float, grounded: bool) -> SensorFrame:
        """The readings at ``t_s``: one noise draw per time instant (the frame is kept until :attr:`frame` is reset)."""
        if self.frame is not None:
            return self.frame
        row = self.noise_row
        if self.noise_on:
            if row == len(self.noise_rows):
                self.rng.standard_normal(out=self.noise_rows)
                row = 0
            self.noise_row = row + 1
        # one array of readings per frame, the frame's arrays views of it (nobody else holds it)
        r = np.zeros(sn.N_READINGS)
        b = self.block
        sn.sensor_readings_at(b.x, b.mot, b.geo, b.prm, b.air, grounded,
                              self.noise_flat, row * sn.N_NOISE, b.levels, b.d, r)
        self.frame = frame_of(t_s, r, self.voltage_v)
        return self.frame

    def reserve_row(self) -> int:
        """The noise row of the next instant, drawing a block first if it is used up (never with noise off: 0 then)."""
        row = self.noise_row
        if row == self.noise_rows_n:
            # drawn now, as sense() would after the step (the generator is the noise's own)
            self.rng.standard_normal(out=self.noise_rows)
            row = self.noise_row = 0
        return row

    def take_row(self, row: int, t_s: float, r: np.ndarray) -> SensorFrame:
        """Row ``row`` is used by readings ``r`` at ``t_s``: their frame is the current one."""
        if self.noise_on:
            self.noise_row = row + 1
        self.frame = frame = frame_of(t_s, r, self.voltage_v)
        return frame
