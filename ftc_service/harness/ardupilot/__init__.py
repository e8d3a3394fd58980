"""ArduPilot SITL in the loop, on octo-ftc's plant: launching ``arducopter`` against the
JSON physics (``ftc sitl --ardupilot-json``), flying it as a ground station would, and the
side-by-side comparison of ArduPilot alone with ArduPilot plus octo-ftc
(docs/ardupilot.md). Needs an ArduCopter SITL binary: ``OCTO_FTC_ARDUPILOT_SITL``.
"""

__all__ = ["cli", "compare", "flight", "judge", "launch", "pilot"]
