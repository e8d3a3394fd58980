"""Compile (or load from numba's cache) every kernel of the SITL before it says it is ready.

numba compiles a ``@njit`` function the first time it is called with new argument types.
On a fresh clone that is several seconds of CPU, and it used to fall inside the SITL's
first seconds of service: a first ``ftc sitl`` answered nothing for that long and the
``ftc inject`` processes of ``ftc demo`` gave up on it. :func:`warm_up` flies a throwaway
:class:`sitl.plant.Plant` through the calls the SITL and ``ftc simulate`` make (lockstep
periods, separate command / step / sense calls, every fault kind, a scheduled fault, gusts,
a parachute release, a touchdown, the truth logs and their state.csv formatter), so each
kernel is compiled for the argument types it meets in service, and numba's cache
(``cache=True``) keeps them for the next start. The real plant is not touched: its noise
stream and its outputs are the same with or without the warm-up.

The kernels are found, not listed: every numba dispatcher defined in a ``sitl`` module
(:func:`kernels`). :attr:`WarmUp.missed` names any the flight did not reach (today none),
so a kernel added later on a path the flight misses shows up in ``python -m sitl.warmup``;
tests/test_sitl_warmup.py checks that after the warm-up a SITL session and a simulated
flight compile nothing.

numba's cache directory: ``NUMBA_CACHE_DIR`` if set (the Docker image sets it), else the
package's own ``__pycache__`` directories when writable (a clone, a venv), else the user's
cache (``$XDG_CACHE_HOME/numba`` or ``~/.cache/numba``). Where none of them is writable
numba refuses to import the kernels at all; :func:`ensure_cache_dir` then points
``NUMBA_CACHE_DIR`` at a directory of the temporary directory (called before the kernels'
modules are imported).

``python -m sitl.warmup [--json]``: warm up and report (the Dockerfile runs it at build time).
"""

from __future__ import annotations

__all__ = ["WarmUp", "cache_dir", "ensure_cache_dir", "kernels", "main", "warm_up"]

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: the modules whose kernels the SITL and ``ftc simulate`` call (others of ``sitl`` already
#: imported are searched too)
KERNEL_MODULES = ("sitl.physics", "sitl.sensors", "sitl.truth")
#: a plain control period of the SITL (s)
_PERIOD_S = 0.005


@dataclass(frozen=True)
class WarmUp:
    """What :func:`warm_up` did: kernels found and missed, signatures compiled (numba's cache
    misses) and loaded from the cache (its hits) in this process, and its wall time."""

    kernels: tuple[str, ...]
    missed: tuple[str, ...]
    compiled: int
    loaded: int
    wall_s: float
    cache_dir: str | None
    signatures: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"kernels": len(self.kernels), "missed": list(self.missed), "compiled": self.compiled,
                "loaded": self.loaded, "wall_s": round(self.wall_s, 3), "cache_dir": self.cache_dir,
                "signatures": self.signatures}


def _writable(path: Path) -> bool:
    """Could this process create files in ``path`` (its first existing ancestor for a missing one)?"""
    while not path.exists():
        if path.parent == path:
            return False
        path = path.parent
    return path.is_dir() and os.access(path, os.W_OK | os.X_OK)


def ensure_cache_dir() -> str | None:
    """Set ``NUMBA_CACHE_DIR`` to a temporary directory where numba would find no cache directory.

    Returns the directory it set, or None (numba's own choice stands). Call it before the
    kernels' modules are imported (``cache=True`` picks the directory at import).
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    package = Path(__file__).resolve().parent
    user = Path(os.environ.get("XDG_CACHE_HOME") or Path("~/.cache").expanduser()) / "numba"
    if _writable(package / "__pycache__") or _writable(user):
        return None
    fallback = str(Path(tempfile.gettempdir()) / f"octo-ftc-numba-{os.getuid()}")
    os.environ["NUMBA_CACHE_DIR"] = fallback
    if "numba" in sys.modules:
        from numba.core import config

        config.reload_config()
    return fallback


def kernels() -> Iterator[tuple[str, Any]]:
    """(``module.name``, dispatcher) of every numba kernel defined in a ``sitl`` module."""
    import importlib

    from numba.core.dispatcher import Dispatcher

    for name in KERNEL_MODULES:
        importlib.import_module(name)
    seen: set[int] = set()
    for mod_name, module in sorted(sys.modules.items()):
        if not (mod_name == "sitl" or mod_name.startswith("sitl.")) or module is None:
            continue
        for attr, obj in sorted(vars(module).items()):
            if (isinstance(obj, Dispatcher) and id(obj) not in seen
                    and getattr(obj.py_func, "__module__", None) == mod_name):
                seen.add(id(obj))
                yield f"{mod_name}.{attr}", obj


def cache_dir() -> str | None:
    """Where numba keeps the SITL's compiled kernels (None if it caches none of them)."""
    for _, kernel in kernels():
        path = getattr(getattr(kernel, "_cache", None), "cache_path", None)
        if path:
            return str(path)
    return None


def _reached(kernel: Any) -> bool:
    """Compiled or loaded in this process, or in numba's cache.

    A kernel called only by other kernels gets no signature of its own when its callers
    are loaded from the cache (their machine code holds it), but its cache index was
    written when they were compiled. An ``inline="always"`` kernel is compiled into its
    callers, never on its own.
    """
    if kernel.signatures or kernel.targetoptions.get("inline") == "always":
        return True
    index = getattr(getattr(getattr(kernel, "_cache", None), "_cache_file", None), "_index_path", None)
    return index is not None and os.path.exists(index)


def _fly(plant: Any, logs: Any, controls: Any, periods: int) -> None:
    for _ in range(periods):
        plant.lockstep(controls, _PERIOD_S, logs.state)


def _exercise(log_dir: Path) -> None:
    """The throwaway flight: every path of :class:`sitl.plant.Plant` that reaches a kernel."""
    import numpy as np

    from sitl.plant import Plant, PlantConfig
    from sitl.truth import RunLogs

    plant = Plant("coax_octo_paper", PlantConfig(gusts=True, parachute=True), seed=1)
    logs = RunLogs(log_dir, keep_state=True).attach(plant)
    climb = np.full(plant.airframe.n_motors, 0.8)
    _fly(plant, logs, climb, 60)                       # on the ground, take-off, climb (lockstep)
    for motor, kind, eff in ((1, "stuck", None), (2, "partial", 0.5), (3, "prop_loss", None),
                             (4, "off", None), (4, "ok", None)):
        plant.inject_fault(motor, kind, eff, source="warm-up")
        _fly(plant, logs, climb, 2)
    plant.schedule_fault(plant.t_s + 0.002, 5, "off", source="warm-up")
    for _ in range(3):                                 # the SITL endpoint's calls, one by one
        plant.set_command(climb)
        plant.advance(_PERIOD_S)
        logs.sample(plant)
        plant.sense()
    plant.derivative()
    plant.rotor_thrusts()
    _ = plant.truth
    plant.place((0.0, 0.0, -20.0), vel_ned_m_s=(0.0, 0.0, 1.0))
    plant.release_parachute(source="warm-up")
    _fly(plant, logs, climb, 4)
    plant.place((0.0, 0.0, -0.01), vel_ned_m_s=(0.0, 0.0, 3.0))
    _fly(plant, logs, np.zeros(plant.airframe.n_motors), 4)                  # a touchdown (here a crash) ends it
    logs.close()
    for name in ("t_s", "x_m"):                        # the summary's reading of state.csv
        _ = logs.state.columns[name]


def warm_up() -> WarmUp:
    """Compile or load every SITL kernel for the types it meets in service.

    Cold, seconds (about 8 s of CPU); warm, about 0.5 s of CPU, nearly all numba's own
    first-use set-up and the cache loads, which the first kernel call would pay anyway.
    """
    ensure_cache_dir()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="octo-ftc-warm-up-") as tmp:
        _exercise(Path(tmp))
    wall = time.perf_counter() - t0
    found = list(kernels())
    missed = tuple(name for name, k in found if not _reached(k))
    compiled = sum(sum(k.stats.cache_misses.values()) for _, k in found)
    loaded = sum(sum(k.stats.cache_hits.values()) for _, k in found)
    return WarmUp(tuple(name for name, _ in found), missed, compiled, loaded, wall, cache_dir(),
                  {name: len(k.signatures) for name, k in found})


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sitl.warmup",
                                     description="compile or load the SITL's numba kernels into numba's cache")
    parser.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    args = parser.parse_args(argv)
    report = warm_up()
    if args.json:
        print(json.dumps(report.as_dict()))
    else:
        print(f"sitl.warmup: {len(report.kernels)} kernels ready in {report.wall_s:.2f} s: {report.compiled} "
              f"signatures compiled, {report.loaded} loaded (numba cache: {report.cache_dir})", file=sys.stderr)
    if report.missed:
        print(f"sitl.warmup: not on the SITL's paths (compiled on first use): {', '.join(report.missed)}",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
