"""What wires the SITL and the service together, for users and tests only: ``ftc simulate``
(in process), ``ftc demo`` and the process rig, ``ftc campaign`` and the benchmarks ``ftc bench
loop|fuzz|restart|detect|campaign``. The one part of ``ftc_service`` that may import ``sitl``; the daemon
never imports it (docs/architecture.md).
"""

__all__ = ["bench_arm_loss", "bench_campaign", "bench_detect", "bench_reconfigure", "bench_fuzz", "bench_loop", "bench_restart", "campaign", "demo",
           "bench_simulate", "fuzz_data", "gcs_mission", "rig", "simulate"]
