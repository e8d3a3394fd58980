"""The control core: pure math, time and state as arguments (no asyncio, socket or
pymavlink). Telemetry samples in (:mod:`.telemetry`), per-period verdicts from a detector
(:mod:`.detectors`), the supervisor's reconfiguration, the flight controller's wrench and
the allocation's motor commands out, sequenced by :class:`.core.FlightCore`.
"""

__all__ = ["allocation", "allocation_baselines", "controller", "core", "detectors", "events", "flight", "guidance",
           "isolation", "loss_fit", "model", "modes", "observer", "parachute", "parts", "safety", "settings", "supervisor",
           "telemetry"]
