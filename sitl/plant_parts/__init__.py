"""The parts :class:`sitl.plant.Plant` is composed of, one job each: the memory block the
compiled code reads, the rigid body, the motors, the sensors, the faults, ground contact
and crashes, the parachute, the wind and the truth events (docs/sitl.md). The plant's
settings and the frames it returns are here too; import them from :mod:`sitl.plant`.
"""

__all__ = ["block", "body", "config", "events", "faults", "frames", "ground", "motors", "parachute", "sensing",
           "wind"]
