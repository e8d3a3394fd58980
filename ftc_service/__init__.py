"""The fault-tolerant flight control service: telemetry checks, the observer, fault
detection and isolation, the supervisor, the flight controller, the asyncio daemon
``ftc run`` and the ``ftc`` command. Imports ``mixers`` and ``ftc_link``; only
``ftc_service.harness`` (demo, simulate, benchmarks) may import ``sitl``
(docs/architecture.md).
"""

__all__ = [
    "allocation", "allocation_baselines", "backlog", "bench_cli", "bench_reconfigure", "cli", "clock",
    "codec", "config", "controller", "core", "daemon", "daemon_cli", "detection", "detection_ardupilot",
    "detection_octo", "detection_px4", "detection_simple", "errors", "events", "gcs", "guidance", "harness",
    "inputs", "isolation", "journal", "loss_fit", "model", "modes", "observer", "parts", "safety", "sdnotify", "summary",
    "supervisor", "telemetry", "tlog", "transport",
    "campaign_results", "campaign_spec", "campaign_stats", "report", "report_campaign", "report_flight",
    "report_html", "series",
]
