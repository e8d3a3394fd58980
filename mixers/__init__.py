"""Offline allocation for the coaxial octorotor: the airframe description, the
effectiveness matrix, the mixer table of every fault set, controllability, and the runtime
allocators. Pure numpy / scipy / qpsolvers; imports no other package of this project
(docs/architecture.md).
"""

__all__ = [
    "airframe", "allocators", "ambiguity", "ardupilot", "arrays", "bank", "bench", "cli", "controllability",
    "effectiveness", "errors", "faultset", "paper", "problem", "qp", "resources", "symmetry",
    "table",
]
