"""The simulated vehicle: the plant (physics, motors, sensors, faults), scenario files, the
truth logs and the MAVLink vehicle endpoint of ``ftc sitl``. Imports ``mixers`` (the
airframe) and ``ftc_link``, never ``ftc_service`` (docs/architecture.md).
"""

__all__ = [
    "bench", "cli", "clock", "commands", "endpoint", "errors", "esc_status", "inject", "params", "physics",
    "plant", "plant_parts", "port", "scenario", "seat", "sensors", "streams", "truth",
]
