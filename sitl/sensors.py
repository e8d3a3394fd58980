"""Sensor model: what the vehicle's estimator, IMU, barometer and ESCs report.

One compiled kernel turns the true state and a vector of standard normal draws into
every reading (attitude and rates from the estimator, NED position and velocity,
the IMU's specific force, barometric altitude, rpm and motor current), so that a
frame costs a few microseconds. White Gaussian noise, one standard deviation per
quantity (see :class:`sitl.plant.PlantConfig`).
"""

from __future__ import annotations

import math

from numba import njit

from sitl.physics import derivative, integrate, motor_targets, rotation_entries, state_values

__all__ = ["lockstep_readings", "sensor_readings"]

N_NOISE = 32
N_READINGS = 37
# noise level vector layout
S_GYRO, S_ATT, S_POS, S_VEL, S_ACC, S_BARO, S_RPM, S_CUR, S_KQ = range(9)
N_LEVELS = 9
# lockstep_readings' outcomes
LOCKSTEP_DONE, LOCKSTEP_EVENT = 0, 1
# the plant's arrays as slices of one block (sitl.plant_parts.block.PlantBlock), so that lockstep_readings
# takes one array argument for all of them: start of each, then the block's size
M_X = 0                          # state x (21)
M_MOT = M_X + 21                 # motor block: commanded speeds, gains, modes (24)
M_GEO = M_MOT + 24               # geometry (4 x 8)
M_PRM = M_GEO + 32               # parameters (N_PARAMS = 23)
M_AIR = M_PRM + 23               # wind the body sees (3)
M_HELD = M_AIR + 3               # held normalised commands (8)
M_CUT = M_HELD + 8               # 1.0 where a motor is cut (8)
M_LEVELS = M_CUT + 8             # noise levels (N_LEVELS = 9)
M_X_SAVED = M_LEVELS + 9         # lockstep's copy of x (21)
M_D = M_X_SAVED + 21             # derivative scratch (21)
M_ROW = M_D + 21                 # one state row (29)
M_WORK = M_ROW + 29              # RK4 scratch (5 x 21)
M_SPEED_PER_SQRT_C = M_WORK + 105  # rotor speed at full command per sqrt of the command (rad/s)
M_H = M_SPEED_PER_SQRT_C + 1     # integration step (s)
M_SIZE = M_H + 1
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)

# readings layout: 0:3 roll pitch yaw, 3:6 p q r, 6:9 pos, 9:12 vel, 12:15 specific force,
# 15:23 rpm, 23:31 current, 31 pressure altitude, 32:36 unused, 36 spare


@njit(cache=True)
def _wrap(a):  # pragma: no cover - compiled
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def sensor_readings(x, mot, geo, prm, wind, grounded, noise, levels, d, out):  # pragma: no cover
    """Fill ``out`` (37,) with the readings of state ``x`` and the frame's N_NOISE draws ``noise``;
    ``d`` is a (21,) scratch array."""
    qw = x[6]
    qx = x[7]
    qy = x[8]
    qz = x[9]
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    s = 2.0 * (qw * qy - qz * qx)
    s = min(1.0, max(-1.0, s))
    pitch = math.asin(s)
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    out[0] = _wrap(roll + levels[1] * noise[3])
    out[1] = pitch + levels[1] * noise[4]
    out[2] = _wrap(yaw + levels[1] * noise[5])
    for k in range(3):
        out[3 + k] = x[10 + k] + levels[0] * noise[k]
        out[6 + k] = x[k] + levels[2] * noise[6 + k]
        out[9 + k] = x[3 + k] + levels[3] * noise[9 + k]
    derivative(x, mot, geo, prm, wind, grounded, d)
    ax = d[3]
    ay = d[4]
    az = d[5] - prm[1]
    # specific force in the body frame: R^T (a - g)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_entries(qw, qx, qy, qz)
    out[12] = r00 * ax + r10 * ay + r20 * az + levels[4] * noise[12]
    out[13] = r01 * ax + r11 * ay + r21 * az + levels[4] * noise[13]
    out[14] = r02 * ax + r12 * ay + r22 * az + levels[4] * noise[14]
    kt = prm[7]
    jr = prm[5]
    for i in range(8):
        w = x[13 + i]
        out[15 + i] = max(0.0, w * 60.0 / (2.0 * math.pi) + levels[6] * noise[15 + i])
        if mot[16 + i] == 2.0:
            torque = 0.0  # freewheeling: the motor is not driven
        else:
            torque = mot[8 + i] * kt * w * w + jr * d[13 + i]
        out[23 + i] = max(0.0, max(torque, 0.0) / levels[8] + levels[7] * noise[23 + i])
    out[31] = -x[2] + levels[5] * noise[31]


# speed: with Plant.lockstep, 10-13 % of ftc simulate paper-iros2015 (bench 2026-12-23)
@njit(cache=True)
def lockstep_readings(mem, controls, grounded, n, rest, tilt_r22_min, noise, out, t_row_s):  # pragma: no cover
    """One lockstep period in one call: command, ``n`` RK4 steps (+ one of ``rest``), readings.

    ``mem`` holds the plant's arrays at the ``M_*`` offsets. The same arithmetic as
    :func:`sitl.physics.motor_targets` (``controls`` -> held commands and speeds),
    :func:`sitl.physics.integrate` (``n`` steps of the integration step, then one
    step of ``rest`` if ``rest > 1e-12``), then :func:`sensor_readings` into
    ``out`` and, if ``t_row_s >= 0``, :func:`sitl.physics.state_values` at ``t_row_s``
    into the row slice. Returns ``LOCKSTEP_DONE``, or ``LOCKSTEP_EVENT`` with the
    state put back as it was and no readings when the step holds an event the caller
    must handle: a take-off, a touchdown, or ``cos(tilt) < tilt_r22_min`` airborne
    at the end (a possible tilt crash). The command stays applied either way.
    """
    x = mem[M_X:M_X + 21]
    mot = mem[M_MOT:M_MOT + 24]
    geo = mem[M_GEO:M_GEO + 32]
    prm = mem[M_PRM:M_PRM + 23]
    wind = mem[M_AIR:M_AIR + 3]
    x_saved = mem[M_X_SAVED:M_X_SAVED + 21]
    work = mem[M_WORK:M_WORK + 105].reshape((5, 21))
    motor_targets(controls, mem[M_HELD:M_HELD + 8], mem[M_CUT:M_CUT + 8], mem[M_SPEED_PER_SQRT_C], mot)
    for k in range(21):
        x_saved[k] = x[k]
    event, done, now_grounded = integrate(x, mot, geo, prm, wind, mem[M_H], n, grounded, work)
    if event == 0 and now_grounded == grounded and rest > 1e-12:
        event, done, now_grounded = integrate(x, mot, geo, prm, wind, rest, 1, grounded, work)
    if event == 0 and now_grounded == grounded and not grounded:
        if 1.0 - 2.0 * (x[7] * x[7] + x[8] * x[8]) < tilt_r22_min:
            event = 1
    if event != 0 or now_grounded != grounded:
        for k in range(21):
            x[k] = x_saved[k]
        return LOCKSTEP_EVENT
    sensor_readings(x, mot, geo, prm, wind, grounded, noise, mem[M_LEVELS:M_LEVELS + 9], mem[M_D:M_D + 21], out)
    if t_row_s >= 0.0:
        state_values(t_row_s, x, mot, geo, prm, mem[M_ROW:M_ROW + 29])
    return LOCKSTEP_DONE
