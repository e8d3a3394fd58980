"""The wind the body sees: the steady wind and, with ``gusts``, a first-order Gauss-Markov gust."""

from __future__ import annotations

__all__ = ["Wind"]

import math

import numpy as np

from sitl.plant_parts.block import PlantBlock
from sitl.plant_parts.config import PlantConfig


class Wind:
    """Steady wind plus gust in ``block.air`` (m/s, NED); the gust is updated every ``gust_update_s``."""

    def __init__(self, block: PlantBlock, cfg: PlantConfig, rng: np.random.Generator) -> None:
        self.config = cfg
        self.rng = rng
        self.gusts = cfg.gusts
        self.steady = np.array(cfg.wind_ned_m_s, dtype=float)
        self.gust = np.zeros(3)
        self.air = block.air
        self.air[:] = self.steady + self.gust
        self.step_ns = max(1, round(cfg.gust_update_s * 1e9))
        self.next_ns = self.step_ns

    def update(self) -> None:
        """The next gust sample (due at :attr:`next_ns`)."""
        cfg = self.config
        a = math.exp(-cfg.gust_update_s / cfg.gust_time_constant_s)
        self.gust = a * self.gust + math.sqrt(1.0 - a * a) * cfg.gust_std_m_s * self.rng.standard_normal(3)
        self.air[:] = self.steady + self.gust
        self.next_ns += self.step_ns

    def quiet_until(self, t_end_ns: int) -> bool:
        """No gust update falls in (now, ``t_end_ns``]."""
        return not self.gusts or self.next_ns > t_end_ns
