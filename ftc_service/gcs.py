"""The GCS link: the companion computer as a relay between ground station and vehicle.

Towards the ground station go every packet of the vehicle (unchanged bytes, so the GCS
sees the vehicle's own ids and sequence numbers) and the service's own reports
(HEARTBEAT, STATUSTEXT, NAMED_VALUE_FLOAT). From the ground station, every packet is
relayed to the vehicle unchanged (a COMMAND_LONG MAV_CMD_INJECT_FAILURE from MAVProxy
reaches the SITL, and its COMMAND_ACK comes back on the way above), except:

- commands addressed to the service itself (``target_component`` = the service's
  component): answered here with COMMAND_ACK ``MAV_RESULT_UNSUPPORTED``, since the
  service takes no commands yet;
- packets that claim the vehicle's or the service's system id: a GCS never has those,
  so they are echoes of a misrouted link, counted as foreign and dropped (relaying them
  would loop);
- on a signed GCS link, an unsigned HEARTBEAT (passed on by the link for display only):
  logged, not relayed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from ftc_link.framing import is_display_only
from ftc_service.codec import header_ids
from ftc_service.transport import Transport

if TYPE_CHECKING:
    from ftc_service.daemon import Daemon


class GcsLink:
    """Relay between the ground-station link and the daemon's vehicle link."""

    def __init__(self, transport: Transport, daemon: "Daemon") -> None:
        self.transport = transport
        self.daemon = daemon
        self.to_gcs = 0
        self.to_vehicle = 0
        self.answered = 0
        self.foreign = 0

    def forward_to_gcs(self, packet: bytes | bytearray) -> None:
        """Send one packet (the vehicle's or the service's own) to the ground station."""
        self.transport.send_nowait(packet)
        self.to_gcs += 1

    async def run(self) -> None:
        """Relay what the ground station sends until the link closes."""
        recv = self.transport.recv
        while True:
            self.on_gcs_message(await recv())

    def on_gcs_message(self, msg: mavlink.MAVLink_message) -> None:
        """Log one packet from the GCS and relay it or answer it."""
        daemon = self.daemon
        buf = msg.get_msgbuf()
        if daemon.tlog is not None:
            daemon.tlog.add(daemon.clock.time_usec(), buf)
        opts = daemon.options
        if header_ids(buf)[1] in (opts.vehicle_system_id, opts.system_id):
            self.foreign += 1
        elif is_display_only(msg):
            pass  # an unsigned HEARTBEAT on a signed GCS link: logged, never relayed
        elif (getattr(msg, "target_system", None) == opts.system_id
              and getattr(msg, "target_component", None) == opts.component_id):
            self._answer(msg)
        else:
            daemon.vehicle.send_nowait(buf)
            self.to_vehicle += 1
        if daemon.tlog is not None:
            daemon.flush_tlog()

    def _answer(self, msg: mavlink.MAVLink_message) -> None:
        if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
            packet = self.daemon.encoder.command_ack(
                msg.command, mavlink.MAV_RESULT_UNSUPPORTED, msg.get_srcSystem(),
                msg.get_srcComponent())
            self.forward_to_gcs(packet)
            if self.daemon.tlog is not None:
                self.daemon.tlog.add(self.daemon.clock.time_usec(), packet)
            self.answered += 1

    def close(self) -> None:
        self.transport.close()

    def summary(self) -> dict[str, Any]:
        """Counters of the GCS link."""
        stats = self.transport.stats
        return {"gcs_received": stats.received, "gcs_malformed": stats.malformed,
                "gcs_foreign": self.foreign, "gcs_to_vehicle": self.to_vehicle,
                "gcs_answered": self.answered, "to_gcs": self.to_gcs,
                "gcs_unsigned": stats.unsigned, "gcs_bad_signature": stats.bad_signature,
                "gcs_replayed": stats.replayed}
