"""Ground-station support: the daemon's parameters (:mod:`.params`), commands, missions,
flight modes, the pilot of ground-station control, the server answering a ground station,
its wiring (:mod:`.setup`) and the relay link (:mod:`.link`). Imports the control core
and the link layer, never the daemon runtime: the daemon hands it narrow seams.
"""

__all__ = ["commands", "link", "mission", "modes", "params", "pilot", "server", "setup"]
