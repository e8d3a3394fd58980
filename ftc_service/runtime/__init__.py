"""The daemon runtime of ``ftc run``: the vehicle link's decoding (:mod:`.codec`), input
checks (:mod:`.inputs`), the vehicle clock (:mod:`.clock`), the backlog after a stall,
the control loop (:mod:`.daemon`), the journal, the tlog, ``series.csv``, systemd notify
and the settings (:mod:`.config`). Composes :mod:`ftc_service.control` and
:mod:`ftc_service.gcs`; neither imports it back.
"""

__all__ = ["backlog", "clock", "codec", "config", "daemon", "daemon_cli", "inputs", "journal", "sdnotify",
           "series", "tlog"]
