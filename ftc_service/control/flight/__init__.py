"""The flight controller's parts, composed by :class:`ftc_service.control.controller.FlightController`:
its settings (:mod:`.settings`), the cascade of position, tilt and yaw loops (:mod:`.law`),
the spinning descent (:mod:`.spin`), the reference and the guidance command shaping it
(:mod:`.reference`), the take-off climb and the landing descent (:mod:`.vertical`) and the
scripted plan's progress (:mod:`.plan`)."""

__all__ = ["law", "plan", "reference", "settings", "spin", "vertical"]
