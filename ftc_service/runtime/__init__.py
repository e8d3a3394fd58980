"""The daemon runtime of ``ftc run``: the vehicle link's decoding (:mod:`.codec`), input
checks (:mod:`.inputs`), the vehicle clock (:mod:`.clock`), the backlog after a stall,
the daemon (:mod:`.daemon`) composed of its parts: the vehicle link
(:mod:`.vehicle_link`, :mod:`.catchup`), the control loop (:mod:`.loop`, :mod:`.watch`),
the journal (:mod:`.flight_journal`, :mod:`.journal`) and the reporting
(:mod:`.reporting`, :mod:`.tlog`, :mod:`.series`); its options (:mod:`.options`),
systemd notify and the settings (:mod:`.config`). Composes :mod:`ftc_service.control` and
:mod:`ftc_service.gcs`; neither imports it back.
"""

__all__ = ["backlog", "catchup", "clock", "codec", "config", "daemon", "daemon_cli", "flight_journal", "inputs",
           "journal", "loop", "options", "reporting", "sdnotify", "series", "tlog", "vehicle_link", "watch"]
