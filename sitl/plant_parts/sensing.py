"""The vehicle's sensors: the noise draws (one per time instant) and the frame of the current instant."""

from __future__ import annotations

__all__ = ["Sensors"]

import numpy as np

from sitl import sensors as sn
from sitl.plant_parts.block import PlantBlock
from sitl.plant_parts.config import PlantConfig
from sitl.plant_parts.frames import SensorFrame, frame_of


class Sensors:
    """Noise levels (``block.levels``), the next frame's noise, and the frame of the current instant."""

    def __init__(self, block: PlantBlock, cfg: PlantConfig, rng: np.random.Generator) -> None:
        self.block = block
        self.rng = rng
        self.frame: SensorFrame | None = None
        self.noise_on = cfg.noise
        self.noise = np.zeros(sn.n_noise(block.n_motors))    # the next frame's standard normal draws (zeros without noise)
        self.noise_drawn = False             # noise holds draws no frame has used yet
        self.voltage_v = cfg.battery_voltage_v
        levels = block.levels
        levels[[sn.S_GYRO, sn.S_ATT, sn.S_POS, sn.S_VEL, sn.S_ACC, sn.S_BARO, sn.S_RPM, sn.S_CUR]] = [
            cfg.gyro_noise_rad_s, cfg.attitude_noise_rad, cfg.position_noise_m, cfg.velocity_noise_m_s,
            cfg.accel_noise_m_s2, cfg.baro_noise_m, cfg.rpm_noise_rpm, cfg.current_noise_a]
        levels[sn.S_KQ] = cfg.motor_torque_constant_nm_a

    def sense(self, t_s: float, grounded: bool) -> SensorFrame:
        """The readings at ``t_s``: one noise draw per time instant (the frame is kept until :attr:`frame` is reset)."""
        if self.frame is not None:
            return self.frame
        self.draw_noise()
        self.noise_drawn = False
        # one array of readings per frame, the frame's arrays views of it (nobody else holds it)
        r = np.zeros(sn.n_readings(self.block.n_motors))
        b = self.block
        sn.sensor_readings(b.x, b.mot, b.geo, b.prm, b.air, grounded, self.noise, b.levels, b.d, r)
        self.frame = frame_of(t_s, r, self.voltage_v, self.block.n_motors)
        return self.frame

    def draw_noise(self) -> None:
        """The next frame's noise draws into :attr:`noise`, unless they are there (a lockstep that fell back to sense)."""
        if self.noise_on and not self.noise_drawn:
            self.rng.standard_normal(out=self.noise)
            self.noise_drawn = True

    def take(self, t_s: float, r: np.ndarray) -> SensorFrame:
        """Readings ``r`` at ``t_s`` used the drawn noise: their frame is the current one."""
        self.noise_drawn = False
        self.frame = frame = frame_of(t_s, r, self.voltage_v, self.block.n_motors)
        return frame
