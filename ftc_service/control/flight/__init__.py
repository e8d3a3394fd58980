"""The flight controller's parts, composed by :class:`ftc_service.control.controller.FlightController`:
its settings (:mod:`.settings`), the position, tilt and yaw loops (:mod:`.law`), the
spinning descent (:mod:`.spin`), the reference and the guidance command shaping it
(:mod:`.reference`), the landing descent (:mod:`.descent`) and the scripted plan's
progress (:mod:`.plan`)."""

__all__ = ["descent", "law", "plan", "reference", "settings", "spin"]
