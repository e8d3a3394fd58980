"""ESC_STATUS (291) for pymavlink's common dialect, which does not ship it.

The message is upstream MAVLink common (``index`` uint8, ``time_usec`` uint64,
``rpm`` int32[4], ``voltage`` float[4], ``current`` float[4]); its CRC_EXTRA is 10
(checked in the tests from the field list). Only packing is needed by the SITL; the
class is not registered in the dialect's message map, so nothing else changes.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

from pymavlink.dialects.v20 import common as mav

MSG_ID_ESC_STATUS = 291
ESC_STATUS_CRC_EXTRA = 10


class MAVLinkEscStatus(mav.MAVLink_message):
    """ESC information for four motors from ``index`` (0: motors 1-4, 4: motors 5-8)."""

    id = MSG_ID_ESC_STATUS
    msgname = "ESC_STATUS"
    fieldnames = ["index", "time_usec", "rpm", "voltage", "current"]
    ordered_fieldnames = ["time_usec", "rpm", "voltage", "current", "index"]
    fieldtypes = ["uint8_t", "uint64_t", "int32_t", "float", "float"]
    crc_extra = ESC_STATUS_CRC_EXTRA
    unpacker = struct.Struct("<Q4i4f4fB")
    instance_field = "index"
    instance_offset = 56

    def __init__(self, index: int, time_usec: int, rpm: Sequence[int], voltage: Sequence[float],
                 current: Sequence[float]) -> None:
        mav.MAVLink_message.__init__(self, MSG_ID_ESC_STATUS, "ESC_STATUS")
        self._fieldnames = self.fieldnames
        self._instance_field = self.instance_field
        self._instance_offset = self.instance_offset
        self.index = index
        self.time_usec = time_usec
        self.rpm = list(rpm)
        self.voltage = list(voltage)
        self.current = list(current)

    def pack(self, mavlink: mav.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.time_usec, *self.rpm, *self.voltage, *self.current, self.index)
        return self._pack(mavlink, self.crc_extra, payload, force_mavlink1=force_mavlink1)


def pack_esc_status(mav: mav.MAVLink, t_s: float, index: int, rpm: Sequence[float],
                    voltage: Sequence[float] = (0.0,) * 4,
                    current: Sequence[float] = (0.0,) * 4) -> bytes:
    """One packed ESC_STATUS packet from ``mav``'s ids and sequence (for tools and tests)."""
    return MAVLinkEscStatus(index, int(round(t_s * 1e6)), [int(round(x)) for x in rpm[:4]],
                            voltage, current).pack(mav)
