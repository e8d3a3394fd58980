"""The vehicle backends of ``ftc run``: how the daemon talks to what flies.

One interface (:class:`ftc_service.runtime.backends.base.VehicleBackend`), two
implementations: ``actuators`` (:mod:`.actuators`, octo-ftc's own SITL or a vehicle that
takes eight motor commands each period) and ``ardupilot`` (:mod:`.ardupilot`, ArduPilot
with octo-ftc's Lua mixer: the daemon observes and switches the mixer). :mod:`.servo`
pairs ArduPilot's motor outputs with its attitude samples; :mod:`.mixer_switch` is the
request/confirm/retry state of the mixer switch; :mod:`.preflight` the start checks.
"""

__all__ = ["actuators", "ardupilot", "base", "esc", "mixer_switch", "preflight", "servo", "settings"]
