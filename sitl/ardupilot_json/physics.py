"""The lockstep rules of the JSON backend: one new servo frame = one plant step.

:class:`JsonPhysics` is the memory seam: :meth:`JsonPhysics.handle` takes one datagram's
bytes and returns the reply's bytes (or None: dropped), with no socket and no clock.

- A packet of a wrong size or an unknown magic, or with frame rate 0, is counted
  (``bad_size``, ``bad_magic``, ``bad_frame_rate``) and dropped: no reply.
- A new frame (a frame count above the last) steps the plant by ``1 / frame_rate`` s
  (rounded to the plant's nanosecond clock) under the PWM it carries, then replies.
  A gap in the frame count (``frames_skipped``) is still one step: ArduPilot only counts
  a frame on when it got a reply, so a gap is not lost time.
- A repeated frame count (ArduPilot resends its frame after 1 s without a reply)
  does not step: it gets the last reply again (``repeated_frames``).
- A frame count below the last (ArduPilot restarted) re-initialises the plant
  (``restarts``, a ``physics_reset`` truth record; scenario faults scheduled again, the
  state rows start again at t = 0) and then steps it with that packet.
- Silence: nothing steps; the plant's time stands still.

PWM to thrust: channel k (1-based, k <= the airframe's motor count) drives ArduPilot's
motor k, that is airframe motor ``airframe.ardupilot.motor_order[k - 1]``; its command is
``ThrustCurve.thrust_from_pwm(pwm)`` (a fraction of ``Airframe.max_thrust_n``, which is
how the plant takes a motor command; its first-order motor lag stays). A PWM of 0 is an
unpowered output: that motor is off. A PWM outside 900-2100 us on a motor channel is
counted (``pwm_out_of_range``, per value) and that motor is treated as stopped (a pulse
no ESC accepts: the ESC does not drive the motor); 900-1000 and 2000-2100 are in the
ESC's range and clip to no thrust and full thrust by the curve.

Parachute: with a parachute fitted (``PlantConfig.parachute``) the physics reads one
servo channel (:data:`PARACHUTE_CHANNEL` by default) that ArduPilot drives with
SERVOn_FUNCTION 27 (parachute release, CHUTE_TYPE 10 = servo, CHUTE_SERVO_OFF 1100,
CHUTE_SERVO_ON 1300): once that channel has read "off" (900 up to
:data:`PARACHUTE_ON_US`), a rise to :data:`PARACHUTE_ON_US` or more releases the plant's
parachute (:meth:`sitl.plant.Plant.release_parachute`, source ``ardupilot_servo``). An
unassigned output (ArduPilot's SITL holds it at its start value 1000, or 0) never rises,
so it never releases one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from mixers.ardupilot.curve import ThrustCurve
from sitl.ardupilot_json.packet import PhysicsState, ServoPacket, decode_servo, encode_reply
from sitl.errors import SitlError
from sitl.plant import Plant
from sitl.truth import RunLogs

__all__ = ["COUNTERS", "PARACHUTE_CHANNEL", "PARACHUTE_ON_US", "PWM_VALID_US", "JsonPhysics",
           "motor_commands", "specific_force_body"]

PWM_VALID_US = (900, 2100)
PARACHUTE_CHANNEL = 9
PARACHUTE_ON_US = 1200  # between CHUTE_SERVO_OFF (1100) and CHUTE_SERVO_ON (1300)
COUNTERS = ("packets", "frames", "bad_size", "bad_magic", "bad_frame_rate", "repeated_frames", "frames_skipped",
            "restarts", "pwm_out_of_range")


def motor_commands(pwm_us: np.ndarray, motor_order: tuple[int, ...], curve: ThrustCurve) -> tuple[np.ndarray, int]:
    """The plant's motor commands (airframe order, fractions of max thrust) from the
    motor channels' PWM (ArduPilot order), and how many values were out of range."""
    pwm = np.asarray(pwm_us[:len(motor_order)], dtype=float)
    valid = (pwm >= PWM_VALID_US[0]) & (pwm <= PWM_VALID_US[1])
    fractions = np.where(valid, curve.thrust_from_pwm(pwm), 0.0)
    command = np.zeros(len(motor_order))
    command[np.asarray(motor_order) - 1] = fractions
    return command, int(np.count_nonzero(~valid & (pwm != 0.0)))


def specific_force_body(quat_wxyz: np.ndarray, accel_ned_m_s2: np.ndarray, gravity_m_s2: float) -> np.ndarray:
    """What an accelerometer reads (body FRD, m/s^2): ``R^T (a - g)``, g = (0, 0, +g) in NED."""
    w, x, y, z = (float(v) for v in quat_wxyz)
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    return np.asarray(r.T @ (np.asarray(accel_ned_m_s2, dtype=float) - np.array([0.0, 0.0, gravity_m_s2])))


class JsonPhysics:
    """The plant behind ArduPilot's JSON protocol (the rules are in the module docstring).

    Parameters
    ----------
    make_plant
        Builds the plant in its initial state, scenario faults scheduled (called now and
        on every ArduPilot restart).
    curve
        The thrust curve both ends pin (:data:`mixers.ardupilot.curve.PINNED_PARAMS`).
    logs
        truth.jsonl and state.csv, or None.
    parachute_channel
        The servo channel (1-based) of the parachute release, read only with a parachute fitted.
    on_restart
        Called with the new plant after a re-initialisation.
    """

    def __init__(self, make_plant: Callable[[], Plant], *, curve: ThrustCurve | None = None,
                 logs: RunLogs | None = None, parachute_channel: int = PARACHUTE_CHANNEL,
                 on_restart: Callable[[Plant], None] | None = None) -> None:
        self._make_plant = make_plant
        self.curve = curve or ThrustCurve()
        self.logs = logs
        self.parachute_channel = parachute_channel
        self.on_restart = on_restart
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.plant = self._new_plant()
        self.last_frame: int | None = None
        self._reply: bytes | None = None
        self._chute_low_seen = False
        self._idle: list[bool] = []
        self._idle_us = float(self.curve.pwm_from_thrust(0.0)) + 0.5  # MOT_SPIN_MIN's PWM, and rounding

    def _new_plant(self) -> Plant:
        plant = self._make_plant()
        if plant.airframe.ardupilot is None:
            raise SitlError(f"airframe {plant.airframe.name!r} has no [ardupilot] section (motor_order): "
                            "the JSON backend cannot map ArduPilot's outputs to its motors")
        self._motor_order = tuple(plant.airframe.ardupilot.motor_order)
        if self.logs is not None:
            self.logs.attach(plant)
        return plant

    def handle(self, data: bytes) -> bytes | None:
        """One datagram from ArduPilot; the reply to send back, or None (dropped)."""
        self.counters["packets"] += 1
        pkt = decode_servo(data)
        if isinstance(pkt, str):
            self.counters[pkt] += 1
            return None
        if pkt.frame_rate_hz == 0:
            self.counters["bad_frame_rate"] += 1
            return None
        last = self.last_frame
        if last is not None:
            if pkt.frame_count == last and self._reply is not None:
                self.counters["repeated_frames"] += 1
                return self._reply
            if pkt.frame_count < last:
                self._restart(pkt)
            elif pkt.frame_count > last + 1:
                self.counters["frames_skipped"] += pkt.frame_count - last - 1
        self.step(pkt)
        self.last_frame = pkt.frame_count
        self._reply = encode_reply(self.state())
        return self._reply

    def _restart(self, pkt: ServoPacket) -> None:
        """ArduPilot restarted (its frame count went back): a fresh plant."""
        self.counters["restarts"] += 1
        if self.logs is not None:
            self.logs.write({"t_s": round(self.plant.t_s, 6), "kind": "physics_reset",
                             "last_frame": self.last_frame, "frame": pkt.frame_count})
            self.logs.state.rewind()
        self.plant = self._new_plant()
        self._chute_low_seen = False
        if self.on_restart is not None:
            self.on_restart(self.plant)

    def step(self, pkt: ServoPacket) -> None:
        """One plant step of ``1 / frame_rate`` s under the packet's PWM."""
        command, bad = motor_commands(np.asarray(pkt.pwm_us), self._motor_order, self.curve)
        self.counters["pwm_out_of_range"] += bad
        self.counters["frames"] += 1
        self._watch_parachute(pkt.pwm_us)
        self._watch_idle(pkt.pwm_us)
        self.plant.lockstep(command, 1.0 / pkt.frame_rate_hz, self.logs.state if self.logs is not None else None)

    def _watch_idle(self, pwm_us: tuple[int, ...]) -> None:
        """A truth record ``motor_output_idle`` when a motor's PWM drops to the no-thrust point
        (MOT_SPIN_MIN) while another motor still has thrust: the moment a switched mixer
        takes a motor out, in plant time (docs/sitl.md)."""
        order, idle_us = self._motor_order, self._idle_us
        idle = [0 < pwm_us[k] <= idle_us for k in range(len(order))]
        if len(self._idle) == len(idle) and not all(idle) and self.logs is not None:
            for k, now in enumerate(idle):
                if now and not self._idle[k]:
                    self.logs.write({"t_s": round(self.plant.t_s, 6), "kind": "motor_output_idle",
                                     "motor": order[k], "ardupilot_motor": k + 1, "pwm_us": int(pwm_us[k])})
        self._idle = idle

    def _watch_parachute(self, pwm_us: tuple[int, ...]) -> None:
        plant = self.plant
        if not plant.config.parachute or plant.parachute_released or self.parachute_channel > len(pwm_us):
            return
        pwm = pwm_us[self.parachute_channel - 1]
        if PWM_VALID_US[0] <= pwm < PARACHUTE_ON_US:
            self._chute_low_seen = True
        elif self._chute_low_seen and PARACHUTE_ON_US <= pwm <= PWM_VALID_US[1]:
            self._chute_low_seen = False  # one request per rise
            plant.release_parachute(source="ardupilot_servo")

    def state(self) -> PhysicsState:
        """The plant's true state as the reply carries it."""
        truth = self.plant.truth
        accel_ned = self.plant.derivative()[3:6]
        gravity = self.plant.airframe.body.gravity_m_s2
        return PhysicsState(truth.t_s, truth.rates_rad_s.tolist(),
                            specific_force_body(truth.quat_wxyz, accel_ned, gravity).tolist(),
                            truth.pos_ned_m.tolist(), truth.vel_ned_m_s.tolist(), truth.quat_wxyz.tolist())

    def summary(self) -> dict[str, Any]:
        """The counters and the last frame, for the exit summary."""
        return {**self.counters, "last_frame": self.last_frame}
