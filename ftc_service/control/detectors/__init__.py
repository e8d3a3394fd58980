"""Fault detectors: the interface (:mod:`.base`) and its implementations, octo-ftc's own
(:mod:`.octo`) and the baselines (:mod:`.px4`, :mod:`.ardupilot`, :mod:`.simple`)."""

__all__ = ["ardupilot", "base", "octo", "px4", "simple"]
