"""The fault-tolerant flight control service, in packages by concern (docs/architecture.md):

- :mod:`ftc_service.control`: the pure control core (observer, detectors, isolation,
  supervisor, flight controller, guidance, allocation, model, modes, parachute, safety);
- :mod:`ftc_service.gcs`: ground-station support (parameters, commands, missions, modes,
  the pilot, the server and the relay link);
- :mod:`ftc_service.runtime`: the asyncio daemon ``ftc run`` (vehicle link, input
  checks, clock, backlog, codec, journal, tlog, systemd notify, settings);
- :mod:`ftc_service.offline`: campaign specs and results, flight summaries, reports;
- :mod:`ftc_service.harness`: what wires the SITL in (``ftc simulate``, ``ftc demo``,
  campaigns, benchmarks), the only part that may import ``sitl``.

Imports ``mixers`` and ``ftc_link``; ``cli`` (and ``bench_cli``) is the composition root.
"""

__all__ = ["bench_cli", "cli", "control", "errors", "gcs", "harness", "offline", "runtime"]
