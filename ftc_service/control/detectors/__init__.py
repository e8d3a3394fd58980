"""Fault detectors: the interface (:mod:`.base`), the registry that names and builds
them (:mod:`.registry`), and the implementations, octo-ftc's own (:mod:`.octo`) and
the baselines (:mod:`.px4`, :mod:`.ardupilot`, :mod:`.simple`)."""

__all__ = ["ardupilot", "base", "octo", "px4", "registry", "simple"]
