"""What wires the SITL and the service together, for users and tests only: ``ftc simulate``
(in process), ``ftc demo`` and the process rig, ``ftc campaign`` and the benchmarks ``ftc bench``, and ``ftc ardupilot`` (ArduCopter SITL on the JSON physics). The one part of ``ftc_service`` that may import ``sitl``; the daemon
never imports it (docs/architecture.md).
"""

__all__ = [
    "ardupilot",
    "bench_arm_loss",
    "bench_campaign",
    "bench_detect",
    "bench_fuzz",
    "bench_holdout",
    "bench_loop",
    "bench_reconfigure",
    "bench_restart",
    "bench_simulate",
    "bench_standin",
    "campaign",
    "demo",
    "fuzz_data",
    "gcs_mission",
    "holdout_attacks",
    "rig",
    "simulate",
]
