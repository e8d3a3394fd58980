"""The pilot of ground-station control: arming, modes, setpoints and missions, flown
through the flight controller's guidance methods.

:class:`Pilot` is pure (vehicle time in, no I/O): the daemon hands it each period's
:class:`VehicleState` (:meth:`Pilot.update`) and each checked request of
:mod:`ftc_service.gcs.commands` (:meth:`Pilot.command`), which it carries out or refuses
with a reason (:class:`ftc_service.gcs.commands.Denied`) according to the vehicle's
state: no take-off unarmed, no disarming in flight unless forced, no target beyond the
geofence, nothing but a forced disarm in an emergency, ... It drives a
:class:`Guidance` (the controller's take-off / go-to / velocity / hold / land) with
positions north and east of home and altitudes above home (home is where the vehicle
armed), and flies the :class:`ftc_service.gcs.mission.MissionStore`'s items in MISSION
mode, reporting each item reached. ``outbox`` collects the mission messages to send,
``notes`` the STATUSTEXTs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink

from ftc_link.geo import GeoOrigin
from ftc_service.gcs.commands import (Altitude, Arm, ChangeSpeed, Denied, Disarm, GotoGlobal, GotoLocal, Land,
                                      MissionStart, Reposition, Request, ReturnToLaunch, SetMissionCurrent,
                                      SetMode, Takeoff, Velocity)
from ftc_service.gcs.mission import MissionItem, MissionStore
from ftc_service.gcs.modes import GcsMode
from ftc_service.gcs.params import GcsFlightSettings

__all__ = ["Guidance", "Pilot", "VehicleState", "LandedState", "SETPOINT_TIMEOUT_S", "AUTO_DISARM_S"]

M = mavlink
#: A velocity setpoint older than this (vehicle s) is dropped for a hold (PX4's offboard loss).
SETPOINT_TIMEOUT_S = 1.0
#: Armed on the ground without a take-off for this long (vehicle s): disarmed (PX4's COM_DISARM_PRFLT).
AUTO_DISARM_S = 10.0
MIN_TARGET_ALT_M = 0.5


class LandedState:
    """MAV_LANDED_STATE values of EXTENDED_SYS_STATE."""

    ON_GROUND = M.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = M.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = M.MAV_LANDED_STATE_TAKEOFF
    LANDING = M.MAV_LANDED_STATE_LANDING


class Guidance(Protocol):
    """What the pilot needs of the flight controller: north/east of home and altitude above
    home (m), speeds m/s, vehicle time s."""

    def takeoff(self, t_s: float, altitude_m: float) -> None: ...
    def goto(self, t_s: float, north_m: float, east_m: float, alt_m: float, speed_m_s: float) -> None: ...
    def velocity(self, t_s: float, vn_m_s: float, ve_m_s: float, vd_m_s: float) -> None: ...
    def hold(self, t_s: float) -> None: ...
    def land(self, t_s: float) -> None: ...
    @property
    def target_reached(self) -> bool: ...


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What the pilot knows of the vehicle at one period.

    ``pos_ned_m``: local NED (m) or None before the first position; ``flying``: the
    controller drives the motors (take-off to touchdown; its end is a landing: the
    vehicle disarms); ``landed``: the controller's last landing finished;
    ``core_mode``: the core's mode (``"emergency"`` takes command away).
    """

    t_s: float
    pos_ned_m: tuple[float, float, float] | None
    flying: bool
    landed: bool
    core_mode: str = "ground"


# 23 fields and about 480 lines: one state machine (the module docstring) of a ground
# station's flight: armed state, mode, the mission item in progress, RTL's stages, the target
# and speed in force, home and origin; its transitions read and write the same state, and the
# mission's own storage and checks live apart (ftc_service/gcs/mission.py).
class Pilot:
    """The state machine of the module docstring.

    Parameters
    ----------
    guidance:
        The controller's guidance methods.
    settings:
        Ground-station flight limits (read at every command: parameters change them).
    mission:
        The mission store flown in MISSION mode.
    """

    def __init__(self, guidance: Guidance, settings: GcsFlightSettings, mission: MissionStore) -> None:
        self.guidance = guidance
        self.settings = settings
        self.mission = mission
        self.origin: GeoOrigin | None = None
        self.armed = False
        self.mode = GcsMode.STANDBY
        self.home_ned_m: tuple[float, float, float] | None = None
        self.state = VehicleState(0.0, None, False, False)
        self.outbox: list[mavlink.MAVLink_message] = []
        self.notes: list[tuple[str, str]] = []  # (text, severity)
        self._armed_at = 0.0
        self._target: tuple[float, float, float] | None = None  # north, east of home, alt above home
        self._speed: float | None = None
        self._last_setpoint_s: float | None = None
        self._velocity = False
        self._rtl_stage = 0
        self._item_phase = ""           # mission: "" (start the item), "fly", "wait", "land"
        self._item_until = 0.0
        self._mission_version = -1
        self._was_flying = False
        #: a forced disarm in flight: the daemon commands the motors off until it restarts
        self.killed = False
        #: False while a scripted plan flies (``control = "plan"``): every request is refused
        self.enabled = True

    # ----------------------------------------------------------------- reports
    @property
    def landed_state(self) -> int:
        if not self.state.flying:
            return LandedState.ON_GROUND
        if self.mode is GcsMode.TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode is GcsMode.LAND or (self.mode is GcsMode.RTL and self._rtl_stage == 3):
            return LandedState.LANDING
        return LandedState.IN_AIR

    @property
    def in_air(self) -> bool:
        return self.state.flying

    def home_global(self) -> tuple[float, float, float] | None:
        """Home as (latitude, longitude, altitude AMSL), or None before arming or without an origin."""
        if self.home_ned_m is None or self.origin is None:
            return None
        return self.origin.to_global(*self.home_ned_m)

    def position_rel(self) -> tuple[float, float, float] | None:
        """The vehicle's (north, east of home, altitude above home), or None."""
        pos, home = self.state.pos_ned_m, self.home_ned_m or self.state.pos_ned_m
        if pos is None or home is None:
            return None
        return pos[0] - home[0], pos[1] - home[1], home[2] - pos[2]

    # ------------------------------------------------------------- each period
    def update(self, state: VehicleState) -> None:
        """Advance modes and the mission with this period's state. A step the controller
        refuses (a mission item it cannot fly now) stops the mission with a STATUSTEXT and
        holds: nothing here may fail the control period."""
        try:
            self._update(state)
        except Denied as err:
            self.notes.append((f"{self.mode.name.lower()} stopped: {err}", "warning"))
            try:
                self._hold_here(state.t_s)
            except Denied:
                pass

    def _update(self, state: VehicleState) -> None:
        self.state = state
        t = state.t_s
        if state.core_mode == "parachute":
            self._set_mode(GcsMode.PARACHUTE)
        elif state.core_mode == "emergency" and self.mode not in (GcsMode.EMERGENCY, GcsMode.PARACHUTE):
            self._set_mode(GcsMode.EMERGENCY)
        if self.mode is GcsMode.PARACHUTE:  # motors cut, under the canopy: down when the core says so
            if state.core_mode in ("landed", "ground"):
                self.armed = False
                self._set_mode(GcsMode.STANDBY)
                self.notes.append(("down under the parachute, disarmed", "info"))
            self._was_flying = state.flying
            return
        if self.home_ned_m is None and state.pos_ned_m is not None and not state.flying:
            self.home_ned_m = state.pos_ned_m  # provisional, as PX4 sets it at the first fix: arming moves it
        touchdown = self._was_flying and not state.flying
        self._was_flying = state.flying
        if self.armed and touchdown:
            store = self.mission
            if self.mode is GcsMode.MISSION and store.current < len(store.items):
                self.outbox += store.reached(store.current)
            self.armed = False
            self._set_mode(GcsMode.STANDBY)
            self.notes.append(("landed, disarmed", "info"))
            return
        if self.armed and not state.flying and self.mode is GcsMode.STANDBY and t - self._armed_at > AUTO_DISARM_S:
            self.armed = False
            self.notes.append((f"disarmed: no take-off within {AUTO_DISARM_S:g} s", "notice"))
            return
        if self.mode is GcsMode.TAKEOFF and state.flying and self.guidance.target_reached:
            self._hold_here(t)
        elif self.mode is GcsMode.GUIDED and self._velocity and self._last_setpoint_s is not None \
                and t - self._last_setpoint_s > SETPOINT_TIMEOUT_S:
            self.notes.append(("setpoints stopped: holding", "warning"))
            self._hold_here(t)
        elif self.mode is GcsMode.RTL:
            self._rtl_step(t)
        elif self.mode is GcsMode.MISSION:
            self._mission_step(t)

    # ---------------------------------------------------------------- commands
    def command(self, req: Request) -> list[mavlink.MAVLink_message]:
        """Carry out one request; the messages it answers with (mission current item).

        Raises
        ------
        Denied
            The vehicle's state forbids it; the message says why.
        """
        if not self.enabled:
            raise Denied('the vehicle flies its scripted plan (control = "plan")')
        if self.mode in (GcsMode.EMERGENCY, GcsMode.PARACHUTE) and not isinstance(req, Disarm):
            raise Denied(f"{self.mode.name.lower()}: the vehicle takes no commands")
        t = self.state.t_s
        if isinstance(req, Arm):
            self.arm(t)
        elif isinstance(req, Disarm):
            self.disarm(req.force)
        elif isinstance(req, Takeoff):
            self.takeoff(t, req.altitude)
        elif isinstance(req, Land):
            self._need_air("land")
            self.guidance.land(t)
            self._set_mode(GcsMode.LAND)
        elif isinstance(req, ReturnToLaunch):
            self._need_air("return")
            self._rtl_stage = 0
            self._set_mode(GcsMode.RTL)
            self._rtl_step(t)
        elif isinstance(req, SetMode):
            return self.set_mode(t, req.mode)
        elif isinstance(req, (Reposition, GotoLocal, GotoGlobal)):
            self.goto(t, req)
        elif isinstance(req, Velocity):
            self.velocity(t, req)
        elif isinstance(req, SetMissionCurrent):
            out = self.mission.set_current(req.seq)
            if not out:
                raise Denied(f"no mission item {req.seq}")
            self._item_phase = ""
            return out
        elif isinstance(req, MissionStart):
            out = self.mission.set_current(req.first)
            if not out:
                raise Denied(f"no mission item {req.first}")
            return out + self.set_mode(t, GcsMode.MISSION)
        elif isinstance(req, ChangeSpeed):
            if req.speed_m_s is not None:
                self._check_speed(req.speed_m_s)
                self._speed = req.speed_m_s
        return []

    def arm(self, t: float) -> None:
        if self.killed:
            raise Denied("the motors were killed in flight (forced disarm): restart the daemon")
        if self.armed:
            return
        if self.state.pos_ned_m is None:
            raise Denied("no position yet: cannot arm")
        if self.state.flying:
            raise Denied("the vehicle is flying")
        self.armed = True
        self._armed_at = t
        self.home_ned_m = self.state.pos_ned_m
        self._speed = None
        self._set_mode(GcsMode.STANDBY)
        self.notes.append(("armed", "info"))

    def disarm(self, force: bool) -> None:
        if self.state.flying and not force:
            raise Denied("in flight: land first (or force the disarm)")
        if not self.armed:
            return
        self.armed = False
        self._set_mode(GcsMode.STANDBY)
        if self.state.flying:
            self.killed = True  # the daemon sends motors off from now on (PX4's forced disarm)
            self.notes.append(("forced disarm in flight: motors off", "critical"))

    def takeoff(self, t: float, altitude: Altitude | None) -> None:
        if not self.armed:
            raise Denied("not armed: arm first")
        if self.state.flying:
            raise Denied("already flying")
        alt = self.settings.takeoff_altitude_m if altitude is None else self._alt_above_home(altitude)
        self._check_alt(alt)
        self.guidance.takeoff(t, alt)
        self._target = (0.0, 0.0, alt)
        self._set_mode(GcsMode.TAKEOFF)

    def set_mode(self, t: float, mode: GcsMode) -> list[mavlink.MAVLink_message]:
        if mode is self.mode:
            return []
        if mode is GcsMode.TAKEOFF:
            self.takeoff(t, None)
        elif mode is GcsMode.HOLD:
            if self.state.flying:
                self._hold_here(t)
            else:
                self._set_mode(GcsMode.STANDBY)
        elif mode is GcsMode.GUIDED:
            self._need_air("fly guided")
            self._hold_here(t)
            self._set_mode(GcsMode.GUIDED)
        elif mode is GcsMode.MISSION:
            if not self.mission.items:
                raise Denied("no mission loaded")
            if not self.armed:
                raise Denied("not armed: arm first")
            self._item_phase = ""
            self._mission_version = self.mission.version
            self._set_mode(GcsMode.MISSION)
            self._mission_step(t)
            return [self.mission.current_message()]
        elif mode is GcsMode.LAND:
            self.command(Land())
        elif mode is GcsMode.RTL:
            self.command(ReturnToLaunch())
        else:
            raise Denied(f"mode {mode.name} cannot be set")
        return []

    def goto(self, t: float, req: Reposition | GotoLocal | GotoGlobal) -> None:
        self._need_air("fly to a point")
        current = self._target or self.position_rel() or (0.0, 0.0, 0.0)
        speed = None
        if isinstance(req, GotoLocal):
            home = self.home_ned_m or (0.0, 0.0, 0.0)
            target = (req.north_m - home[0], req.east_m - home[1], home[2] - req.down_m)
        else:
            n, e = current[0], current[1]
            if req.lat_deg is not None or req.lon_deg is not None:
                lat0, lon0, _ = self._global_of(n, e)
                n, e = self._rel_of(req.lat_deg if req.lat_deg is not None else lat0,
                                    req.lon_deg if req.lon_deg is not None else lon0)
            alt = current[2] if req.altitude is None else self._alt_above_home(req.altitude)
            target = (n, e, alt)
            speed = req.speed_m_s if isinstance(req, Reposition) else None
        self._fly_to(t, target, speed)
        self._velocity = False
        self._last_setpoint_s = t
        self._set_mode(GcsMode.GUIDED)

    def velocity(self, t: float, req: Velocity) -> None:
        self._need_air("fly a velocity")
        speed = math.hypot(req.vn_m_s, req.ve_m_s)
        if speed > self.settings.max_speed_m_s:
            raise Denied(f"speed {speed:.1f} m/s above MPC_XY_VEL_MAX {self.settings.max_speed_m_s:g}")
        self.guidance.velocity(t, req.vn_m_s, req.ve_m_s, req.vd_m_s)
        self._velocity = True
        self._target = None
        self._last_setpoint_s = t
        self._set_mode(GcsMode.GUIDED)

    def parachute(self) -> None:
        """The parachute was released: the vehicle takes no more commands."""
        self._set_mode(GcsMode.PARACHUTE)

    # ------------------------------------------------------------- internals
    def _set_mode(self, mode: GcsMode) -> None:
        # no STATUSTEXT: the HEARTBEAT sent at once on the change shows the mode (ground
        # stations announce it), and the core's event names its own phase ("FTC: mode
        # takeoff"); a second text per change said the same twice
        self.mode = mode

    def _need_air(self, what: str) -> None:
        if not self.state.flying:
            raise Denied(f"on the ground: cannot {what} (take off first)")

    def _hold_here(self, t: float) -> None:
        self.guidance.hold(t)
        self._velocity = False
        self._target = self.position_rel()
        self._set_mode(GcsMode.HOLD)

    def _global_of(self, north: float, east: float) -> tuple[float, float, float]:
        if self.origin is None:
            raise Denied("no GPS origin yet: global targets unknown")
        home = self.home_ned_m or (0.0, 0.0, 0.0)
        return self.origin.to_global(north + home[0], east + home[1], home[2])

    def _rel_of(self, lat: float, lon: float) -> tuple[float, float]:
        if self.origin is None:
            raise Denied("no GPS origin yet: global targets unknown")
        n, e, _ = self.origin.to_ned(lat, lon, self.origin.alt_m)
        home = self.home_ned_m or (0.0, 0.0, 0.0)
        return n - home[0], e - home[1]

    def _alt_above_home(self, altitude: Altitude) -> float:
        if altitude.relative:
            return altitude.value_m
        if self.origin is None:
            raise Denied("no GPS origin yet: altitude above sea level unknown")
        home_down = (self.home_ned_m or self.state.pos_ned_m or (0.0, 0.0, 0.0))[2]
        return altitude.value_m - (self.origin.alt_m - home_down)

    def _check_alt(self, alt: float) -> None:
        s = self.settings
        if not MIN_TARGET_ALT_M <= alt <= s.geofence_altitude_m:
            raise Denied(f"altitude {alt:.1f} m not in [{MIN_TARGET_ALT_M:g}, {s.geofence_altitude_m:g}] "
                         "(GF_MAX_VER_DIST)")

    def _check_speed(self, speed: float) -> None:
        if not 0.0 < speed <= self.settings.max_speed_m_s:
            raise Denied(f"speed {speed:g} m/s not in (0, {self.settings.max_speed_m_s:g}] (MPC_XY_VEL_MAX)")

    def check_target(self, north: float, east: float, alt: float) -> None:
        """Refuse a target beyond the geofence (radius about home, altitude)."""
        self._check_alt(alt)
        dist = math.hypot(north, east)
        if dist > self.settings.geofence_radius_m:
            raise Denied(f"target {dist:.0f} m from home beyond the geofence "
                         f"{self.settings.geofence_radius_m:g} m (GF_MAX_HOR_DIST)")

    def _fly_to(self, t: float, target: tuple[float, float, float], speed: float | None) -> None:
        self.check_target(*target)
        if speed is not None:
            self._check_speed(speed)
        # a speed set earlier (DO_CHANGE_SPEED) stays within MPC_XY_VEL_MAX, lowered since or not
        use = speed if speed is not None else min(self._speed or self.settings.cruise_speed_m_s,
                                                  self.settings.max_speed_m_s)
        self.guidance.goto(t, target[0], target[1], target[2], use)
        self._target = target

    def _rtl_step(self, t: float) -> None:
        """Climb to RTL_RETURN_ALT (if lower), fly home, land."""
        g = self.guidance
        here = self.position_rel()
        if here is None:
            return
        if self._rtl_stage == 0:
            alt = max(here[2], self.settings.rtl_altitude_m)
            g.goto(t, here[0], here[1], min(alt, self.settings.geofence_altitude_m), self.settings.cruise_speed_m_s)
            self._rtl_alt = min(alt, self.settings.geofence_altitude_m)
            self._rtl_stage = 1
        elif self._rtl_stage == 1 and g.target_reached:
            g.goto(t, 0.0, 0.0, self._rtl_alt, self._speed or self.settings.cruise_speed_m_s)
            self._rtl_stage = 2
        elif self._rtl_stage == 2 and g.target_reached:
            g.land(t)
            self._rtl_stage = 3

    # ----------------------------------------------------------------- mission
    def _item_target(self, item: MissionItem) -> tuple[float, float, float]:
        here = self._target or self.position_rel() or (0.0, 0.0, 0.0)
        if item.frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_INT) and (item.x or item.y):
            n, e = self._rel_of(item.lat_deg, item.lon_deg)
        else:
            n, e = here[0], here[1]
        if item.frame == M.MAV_FRAME_GLOBAL_INT:
            alt = self._alt_above_home(Altitude(item.z, False))
        else:
            alt = item.z if item.z > 0 or item.command == M.MAV_CMD_NAV_LAND else here[2]
        return n, e, alt

    def check_item(self, item: MissionItem) -> tuple[int, str] | None:
        """The mission store's check: finite values where used, targets within the geofence,
        a DO_CHANGE_SPEED's speed (param2; -1 or NaN: unchanged) within MPC_XY_VEL_MAX."""
        if item.command in (M.MAV_CMD_NAV_RETURN_TO_LAUNCH,):
            return None
        if item.command == M.MAV_CMD_DO_CHANGE_SPEED:
            speed = _item_speed(item)
            if speed is not None and not 0.0 < speed <= self.settings.max_speed_m_s:
                return M.MAV_MISSION_INVALID_PARAM2, (f"speed {item.param2:g} m/s not in "
                                                      f"(0, {self.settings.max_speed_m_s:g}] (MPC_XY_VEL_MAX)")
            return None
        if item.frame not in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return M.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {item.frame} (use a global frame)"
        if not math.isfinite(item.z):
            return M.MAV_MISSION_INVALID_PARAM7, f"altitude {item.z}"
        if item.command == M.MAV_CMD_NAV_LOITER_TIME and not (math.isfinite(item.param1) and item.param1 >= 0):
            return M.MAV_MISSION_INVALID_PARAM1, f"loiter time {item.param1}"
        if item.command == M.MAV_CMD_NAV_WAYPOINT and math.isfinite(item.param1) and item.param1 < 0:
            return M.MAV_MISSION_INVALID_PARAM1, f"hold time {item.param1}"
        try:
            n, e, alt = self._item_target(item)
            if item.command != M.MAV_CMD_NAV_LAND:
                self.check_target(n, e, alt)
            elif math.hypot(n, e) > self.settings.geofence_radius_m:
                raise Denied(f"landing {math.hypot(n, e):.0f} m from home beyond the geofence")
        except Denied as err:
            return M.MAV_MISSION_DENIED, str(err)
        return None

    def _mission_step(self, t: float) -> None:
        store, g = self.mission, self.guidance
        if store.version != self._mission_version:  # a new upload while flying it: start over
            self._mission_version = store.version
            self._item_phase = ""
        if store.current >= len(store.items):
            self._hold_here(t)
            return
        item = store.items[store.current]
        cmd = item.command
        if self._item_phase == "":
            if cmd == M.MAV_CMD_DO_CHANGE_SPEED:   # the legs after it fly at its speed
                speed = _item_speed(item)
                if speed is not None:
                    self._speed = speed
                self._next_item(t)
                return
            if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                self._rtl_stage = 0
                self.outbox += store.reached(item.seq)
                self._set_mode(GcsMode.RTL)
                self._rtl_step(t)
                return
            n, e, alt = self._item_target(item)
            if cmd == M.MAV_CMD_NAV_LAND:
                here = self.position_rel() or (n, e, 0.0)
                if math.hypot(n - here[0], e - here[1]) > 0.5:
                    g.goto(t, n, e, max(here[2], MIN_TARGET_ALT_M), self._speed or self.settings.cruise_speed_m_s)
                    self._item_phase = "fly"
                else:
                    g.land(t)
                    self._item_phase = "land"
                return
            if not self.state.flying:
                g.takeoff(t, alt)
            else:
                self._fly_to(t, (n, e, alt), None)
            self._item_phase = "fly"
            return
        if self._item_phase == "fly" and g.target_reached:
            if cmd == M.MAV_CMD_NAV_LAND:
                g.land(t)
                self._item_phase = "land"
                return
            if not self.state.flying:
                return
            if cmd == M.MAV_CMD_NAV_TAKEOFF and not self._at_item_alt(item):
                return
            wait = item.param1 if cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME) else 0.0
            if not math.isfinite(wait):
                wait = self.settings.loiter_default_s
            self._item_until = t + max(0.0, wait)
            self._item_phase = "wait"
        if self._item_phase == "wait" and t >= self._item_until:
            self._next_item(t)

    def _at_item_alt(self, item: MissionItem) -> bool:
        here = self.position_rel()
        return here is not None and abs(here[2] - item.z) < 0.3

    def _next_item(self, t: float) -> None:
        store = self.mission
        seq = store.current
        last = seq + 1 >= len(store.items)
        self.outbox += store.reached(seq)
        self._item_phase = ""
        if last:
            self.notes.append(("mission complete, holding", "info"))
            self._hold_here(t)
            return
        self._mission_step(t)


def _item_speed(item: MissionItem) -> float | None:
    """A DO_CHANGE_SPEED item's speed (param2, m/s), ``None`` for "unchanged" (-1 or NaN)."""
    speed = item.param2
    if not math.isfinite(speed) or speed == -1.0:
        return None
    return float(speed)
