"""ESC_STATUS (291), now defined once in the shared link layer :mod:`ftc_link.dialect`;
re-exported here for code written against ``sitl.esc_status``."""

from __future__ import annotations

from ftc_link.dialect import ESC_STATUS_CRC_EXTRA, MSG_ID_ESC_STATUS, MAVLinkEscStatus, pack_esc_status

__all__ = ["MSG_ID_ESC_STATUS", "ESC_STATUS_CRC_EXTRA", "MAVLinkEscStatus", "pack_esc_status"]
