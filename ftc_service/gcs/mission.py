"""The MAVLink mission protocol: the vehicle's side of upload, download, clear, current
item and item reached, for one mission (``MAV_MISSION_TYPE_MISSION``).

:class:`MissionStore` is a state machine without I/O: :meth:`MissionStore.handle` takes
one message from the ground station and the wall time and returns the messages to send
back (pymavlink message objects, packed by the caller under the identity it speaks
with); :meth:`MissionStore.tick` resends a request the ground station did not answer
(every ``retry_s``, at most ``retries`` times, then the upload is dropped and the old
mission kept); an item of the wrong sequence number is answered with a request for the
right one, ``retries`` times per item, then with ``MAV_MISSION_INVALID_SEQUENCE``. An
upload replaces the mission only once every item arrived and passed the check: an item
with a command not flown here is answered with ``MAV_MISSION_UNSUPPORTED``, an item the
``check`` callback refuses (a NaN where MAVLink gives NaN no meaning, beyond the
geofence) with ``MAV_MISSION_INVALID_PARAM*`` or ``MAV_MISSION_DENIED``, and a
STATUSTEXT saying why (``notes``).

Items are kept as MISSION_ITEM_INT holds them (latitude and longitude in 1e-7 degrees);
a ground station that speaks the older MISSION_REQUEST / MISSION_ITEM gets answers in
the same kind. Fence and rally lists are empty: a request for them is answered with a
count of 0, an upload of them with ``MAV_MISSION_UNSUPPORTED``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["MissionItem", "MissionStore", "FLOWN_COMMANDS", "MAX_ITEMS", "item_from_message"]

M = mavlink
#: Mission commands the vehicle flies.
FLOWN_COMMANDS = frozenset({M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND,
                            M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                            M.MAV_CMD_DO_CHANGE_SPEED})
MAX_ITEMS = 500
_INT_FRAMES = {M.MAV_FRAME_GLOBAL: M.MAV_FRAME_GLOBAL_INT,
               M.MAV_FRAME_GLOBAL_RELATIVE_ALT: M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
               M.MAV_FRAME_GLOBAL_TERRAIN_ALT: M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
_FLOAT_FRAMES = {v: k for k, v in _INT_FRAMES.items()}


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One mission item, as MISSION_ITEM_INT carries it (``x``, ``y`` in 1e-7 degrees for
    global frames, ``z`` in m)."""

    seq: int
    frame: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    autocontinue: int = 1

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    def to_int_message(self, target: tuple[int, int], current: int) -> mavlink.MAVLink_message:
        return M.MAVLink_mission_item_int_message(
            target[0], target[1], self.seq, self.frame, self.command, int(self.seq == current),
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x, self.y,
            self.z, M.MAV_MISSION_TYPE_MISSION)

    def to_float_message(self, target: tuple[int, int], current: int) -> mavlink.MAVLink_message:
        frame = _FLOAT_FRAMES.get(self.frame, self.frame)
        glob = frame in _INT_FRAMES
        return M.MAVLink_mission_item_message(
            target[0], target[1], self.seq, frame, self.command, int(self.seq == current),
            self.autocontinue, self.param1, self.param2, self.param3, self.param4,
            self.x * 1e-7 if glob else float(self.x), self.y * 1e-7 if glob else float(self.y),
            self.z, M.MAV_MISSION_TYPE_MISSION)


def item_from_message(msg: mavlink.MAVLink_message) -> MissionItem:
    """MISSION_ITEM_INT or MISSION_ITEM -> :class:`MissionItem` (global frames in the
    integer form).

    Raises
    ------
    ValueError
        A latitude or longitude that is not finite or out of range.
    """
    frame = msg.frame
    if msg.get_type() == "MISSION_ITEM":
        if frame in _INT_FRAMES:
            if not (math.isfinite(msg.x) and math.isfinite(msg.y)) or abs(msg.x) > 90 or abs(msg.y) > 180:
                raise ValueError(f"position {msg.x}, {msg.y} is not a latitude and longitude")
            x, y, frame = round(msg.x * 1e7), round(msg.y * 1e7), _INT_FRAMES[frame]
        else:
            x, y = (round(msg.x), round(msg.y)) if math.isfinite(msg.x) and math.isfinite(msg.y) else (0, 0)
    else:  # MISSION_ITEM_INT: the global frames come in either spelling (MAVLink deprecates the _INT ones)
        x, y, frame = int(msg.x), int(msg.y), _INT_FRAMES.get(frame, frame)
    return MissionItem(msg.seq, frame, msg.command, msg.param1, msg.param2, msg.param3, msg.param4,
                       x, y, float(msg.z), msg.autocontinue)


@dataclass(slots=True)
class _Transfer:
    partner: tuple[int, int]
    count: int
    expected: int
    items: list[MissionItem]
    use_int: bool
    last_s: float
    tries: int = 0
    wrong: int = 0      # items of another sequence number since the last one taken


class MissionStore:
    """The mission and the transfers in progress (see the module docstring).

    Parameters
    ----------
    check:
        ``check(item) -> (MAV_MISSION_RESULT, reason) | None``: None accepts the item.
    retry_s, retries:
        An unanswered request is sent again after ``retry_s`` (wall s), ``retries`` times.
    """

    def __init__(self, check: Callable[[MissionItem], tuple[int, str] | None] | None = None, *,
                 retry_s: float = 1.0, retries: int = 5) -> None:
        self.items: list[MissionItem] = []
        self.current = 0
        self.version = 0              # + 1 at every change of the mission
        self.notes: list[str] = []     # STATUSTEXTs to send (the caller empties it)
        self._check = check or (lambda item: None)
        self._upload: _Transfer | None = None
        self.retry_s = retry_s
        self.retries = retries
        self.uploads = self.downloads = self.refused = 0

    # ------------------------------------------------------------ the protocol
    def handle(self, msg: mavlink.MAVLink_message, now_s: float) -> list[mavlink.MAVLink_message]:
        """The answers to one message from the ground station (empty for others)."""
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        if kind == "MISSION_COUNT":
            return self._on_count(msg, src, mission_type, now_s)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._on_item(msg, src, now_s)
        if kind == "MISSION_REQUEST_LIST":
            count = len(self.items) if mission_type == M.MAV_MISSION_TYPE_MISSION else 0
            return [M.MAVLink_mission_count_message(src[0], src[1], count, mission_type)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._on_request(msg, src, kind == "MISSION_REQUEST_INT")
        if kind == "MISSION_CLEAR_ALL":
            if mission_type == M.MAV_MISSION_TYPE_MISSION:
                self._replace([])
            return [self._ack(src, M.MAV_MISSION_ACCEPTED, mission_type)]
        if kind == "MISSION_SET_CURRENT":
            return self.set_current(msg.seq)
        if kind == "MISSION_ACK":
            self.downloads += 1
        return []

    def tick(self, now_s: float) -> list[mavlink.MAVLink_message]:
        """Resend an unanswered item request; give the upload up after ``retries``."""
        up = self._upload
        if up is None or now_s - up.last_s < self.retry_s:
            return []
        if up.tries >= self.retries:
            self._upload = None
            self.notes.append("mission upload timed out, old mission kept")
            return []
        up.tries += 1
        up.last_s = now_s
        return [self._request(up)]

    def set_current(self, seq: int) -> list[mavlink.MAVLink_message]:
        """Make item ``seq`` the current one (MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT)."""
        if not 0 <= seq < max(1, len(self.items)):
            self.notes.append(f"no mission item {seq}")
            return []
        self.current = seq
        return [self.current_message()]

    def reached(self, seq: int) -> list[mavlink.MAVLink_message]:
        """Item ``seq`` was reached: MISSION_ITEM_REACHED, then the next one is current."""
        out: list[mavlink.MAVLink_message] = [M.MAVLink_mission_item_reached_message(seq)]
        if seq + 1 < len(self.items):
            self.current = seq + 1
        out.append(self.current_message())
        return out

    def current_message(self) -> mavlink.MAVLink_message:
        return M.MAVLink_mission_current_message(self.current, len(self.items))

    # ------------------------------------------------------------ internals
    def _ack(self, dst: tuple[int, int], result: int,
             mission_type: int = M.MAV_MISSION_TYPE_MISSION) -> mavlink.MAVLink_message:
        return M.MAVLink_mission_ack_message(dst[0], dst[1], result, mission_type)

    def _request(self, up: _Transfer) -> mavlink.MAVLink_message:
        cls = M.MAVLink_mission_request_int_message if up.use_int else M.MAVLink_mission_request_message
        return cls(up.partner[0], up.partner[1], up.expected, M.MAV_MISSION_TYPE_MISSION)

    def _replace(self, items: list[MissionItem]) -> None:
        self.items = items
        self.current = 0
        self.version += 1

    def _on_count(self, msg, src, mission_type: int, now_s: float) -> list[mavlink.MAVLink_message]:
        count = msg.count
        if mission_type != M.MAV_MISSION_TYPE_MISSION:
            if count == 0:
                return [self._ack(src, M.MAV_MISSION_ACCEPTED, mission_type)]
            self.refused += 1
            self.notes.append("only missions are stored, no fence or rally points")
            return [self._ack(src, M.MAV_MISSION_UNSUPPORTED, mission_type)]
        if count == 0:
            self._upload = None
            self._replace([])
            return [self._ack(src, M.MAV_MISSION_ACCEPTED)]
        if count > MAX_ITEMS:
            self.refused += 1
            self.notes.append(f"mission of {count} items: at most {MAX_ITEMS}")
            return [self._ack(src, M.MAV_MISSION_NO_SPACE)]
        self._upload = _Transfer(src, count, 0, [], True, now_s)
        return [self._request(self._upload)]

    def _on_item(self, msg, src, now_s: float) -> list[mavlink.MAVLink_message]:
        up = self._upload
        if up is None or src != up.partner:
            return []  # no upload from this sender: an echo or a late retransmission
        if msg.seq != up.expected:
            # a repeat or one out of order: ask for the expected one again, ``retries`` times,
            # then refuse (a ground station answering every request with the wrong item
            # would otherwise be asked forever)
            up.wrong += 1
            if up.wrong > self.retries:
                return self._refuse(src, M.MAV_MISSION_INVALID_SEQUENCE,
                                    f"item {msg.seq} sent {up.wrong} times for item {up.expected}")
            up.last_s = now_s
            return [self._request(up)]
        up.use_int = msg.get_type() == "MISSION_ITEM_INT"
        try:
            item = item_from_message(msg)
        except ValueError as err:
            return self._refuse(src, M.MAV_MISSION_INVALID_PARAM5_X, f"item {msg.seq}: {err}")
        if item.command not in FLOWN_COMMANDS:
            return self._refuse(src, M.MAV_MISSION_UNSUPPORTED, f"item {item.seq}: command {item.command} not flown")
        verdict = self._check(item)
        if verdict is not None:
            return self._refuse(src, verdict[0], f"item {item.seq}: {verdict[1]}")
        up.items.append(replace(item, seq=up.expected))
        up.expected += 1
        up.last_s, up.tries, up.wrong = now_s, 0, 0
        if up.expected < up.count:
            return [self._request(up)]
        self._upload = None
        self._replace(up.items)
        self.uploads += 1
        return [self._ack(src, M.MAV_MISSION_ACCEPTED)]

    def _refuse(self, src, result: int, reason: str) -> list[mavlink.MAVLink_message]:
        self._upload = None
        self.refused += 1
        self.notes.append(f"mission refused, {reason}")
        return [self._ack(src, result)]

    def _on_request(self, msg, src, use_int: bool) -> list[mavlink.MAVLink_message]:
        if getattr(msg, "mission_type", 0) != M.MAV_MISSION_TYPE_MISSION or not 0 <= msg.seq < len(self.items):
            return [self._ack(src, M.MAV_MISSION_INVALID_SEQUENCE, getattr(msg, "mission_type", 0))]
        item = self.items[msg.seq]
        return [item.to_int_message(src, self.current) if use_int else item.to_float_message(src, self.current)]
