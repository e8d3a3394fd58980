"""The fault-tolerant flight control service: telemetry checks, the observer, fault
detection and isolation, the supervisor, the flight controller, the asyncio daemon
``ftc run`` and the ``ftc`` command. Imports ``mixers`` and ``ftc_link``; only
``ftc_service.harness`` (demo, simulate, benchmarks) may import ``sitl``
(docs/architecture.md).
"""

__all__ = [
    "backlog", "bench_cli", "bench_reconfigure", "cli", "clock", "codec", "config", "controller",
    "core", "daemon", "daemon_cli", "errors", "events", "gcs", "harness", "inputs", "isolation",
    "journal", "model", "observer", "safety", "sdnotify", "summary", "supervisor", "telemetry",
    "tlog", "transport",
]
