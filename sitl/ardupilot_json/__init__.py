"""octo-ftc's plant as an ArduPilot JSON physics backend (``ftc sitl --ardupilot-json``).

ArduPilot's SITL (``-f json:HOST``) sends one servo packet per physics frame and waits
for one JSON state reply (``libraries/SITL/SIM_JSON.cpp``); each packet is one lockstep
step of the plant. The parts: :mod:`.packet` (the servo packet and the reply, bytes in
and out), :mod:`.physics` (the lockstep rules, PWM to thrust, the parachute channel),
:mod:`.side_port` (the MAVLink port beside it: HEARTBEAT, fault injection, ESC telemetry
in ArduPilot's numbering) and :mod:`.server` (the two UDP sockets and the command).
docs/sitl.md "ArduPilot JSON physics" is the user's description.
"""

__all__ = ["options", "packet", "physics", "server", "side_port"]
