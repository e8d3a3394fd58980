"""The simulated flight battery: a lithium pack whose voltage sags with the motors' current.

Open-circuit voltage falls linearly with the charge used, from 4.2 V a cell (full) to
3.5 V (empty); the terminal voltage is that minus the pack's internal resistance times
the current. The current is the sum of the motors' modelled currents (the ESC model of
:mod:`sitl.sensors`, from rotor torque, zero when stopped) plus the avionics' constant
draw. The charge is counted by integrating the current over simulated time.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Battery", "BatteryReading"]


@dataclass(frozen=True, slots=True)
class BatteryReading:
    """One reading: terminal voltage (V), current (A), charge used (mAh), remaining (0..1)."""

    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining: float


class Battery:
    """A pack of ``cells`` in series of ``capacity_mah``.

    Parameters
    ----------
    cells, capacity_mah, resistance_ohm, avionics_a:
        Pack size, capacity, internal resistance (whole pack) and the constant current
        of everything but the motors.
    """

    CELL_FULL_V = 4.2
    CELL_EMPTY_V = 3.5

    def __init__(self, cells: int = 4, capacity_mah: float = 10000.0, resistance_ohm: float = 0.02,
                 avionics_a: float = 0.5) -> None:
        if cells < 1 or capacity_mah <= 0 or resistance_ohm < 0 or avionics_a < 0:
            raise ValueError("battery: cells >= 1, capacity > 0, resistance and avionics current >= 0")
        self.cells = cells
        self.capacity_mah = capacity_mah
        self.resistance_ohm = resistance_ohm
        self.avionics_a = avionics_a
        self.consumed_mah = 0.0
        self._t_s: float | None = None
        self._current_a = avionics_a

    def update(self, t_s: float, motor_current_a: float) -> BatteryReading:
        """Integrate the last current up to ``t_s`` and take the motors' current now."""
        if self._t_s is not None and t_s > self._t_s:
            self.consumed_mah += self._current_a * (t_s - self._t_s) / 3.6
        self._t_s = t_s
        self._current_a = max(0.0, motor_current_a) + self.avionics_a
        return self.reading()

    def reading(self) -> BatteryReading:
        remaining = max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)
        ocv = self.cells * (self.CELL_EMPTY_V + (self.CELL_FULL_V - self.CELL_EMPTY_V) * remaining)
        return BatteryReading(max(0.0, ocv - self.resistance_ohm * self._current_a), self._current_a,
                              self.consumed_mah, remaining)
