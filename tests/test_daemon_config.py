"""Daemon settings: defaults, TOML file, FTC_ environment, flags; exit 2 naming the field."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from ftc_service.cli import main
from ftc_service.runtime.config import DaemonSettings, load_settings
from ftc_service.errors import ConfigError


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    import os

    for key in list(os.environ):
        if key.startswith("FTC_"):
            monkeypatch.delenv(key)


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "ftc.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_defaults():
    s = load_settings()
    assert isinstance(s, DaemonSettings)
    assert s.connect == "udpout:127.0.0.1:14560" and s.gcs is None
    assert s.log_dir == Path("ftc-logs") and s.airframe == "coax_octo_paper"
    assert (s.system_id, s.component_id) == (1, 191)
    assert s.telemetry_timeout_s == 0.5 and s.residual_report_hz == 5.0 and s.stop_at_s is None
    assert (s.flight.takeoff_s, s.flight.altitude_m, s.flight.land_s) == (15.0, 1.0, 68.0)
    assert s.core.control_period_s == 0.005 and s.core.use_esc is True
    assert (s.clock_jump_tolerance_s, s.clock_reboot_samples) == (0.1, 10)
    assert (s.gcs_profile, s.gcs_allow_inject) == ("lan", False)
    assert s.resume_window_s == 5.0


def test_file_then_environment_then_flags(tmp_path, monkeypatch):
    path = write(tmp_path, """
connect = "udpout:127.0.0.1:15000"
gcs = "udpin:127.0.0.1:14550"
telemetry_timeout_s = 1.5
[flight]
takeoff_s = 2.0
land_s = 20.0
[core]
use_esc = false
control_period_s = 0.002
[core.isolation]
holdoff_s = 0.7
""")
    s = load_settings(path)
    assert s.connect == "udpout:127.0.0.1:15000" and s.gcs == "udpin:127.0.0.1:14550"
    assert s.telemetry_timeout_s == 1.5
    assert (s.flight.takeoff_s, s.flight.altitude_m, s.flight.land_s) == (2.0, 1.0, 20.0)
    assert s.core.use_esc is False and s.core.control_period_s == 0.002
    assert s.core.isolation.holdoff_s == 0.7
    monkeypatch.setenv("FTC_TELEMETRY_TIMEOUT_S", "0.25")
    monkeypatch.setenv("FTC_CORE__USE_ESC", "true")
    monkeypatch.setenv("FTC_FLIGHT__LAND_S", "30")
    s = load_settings(path)
    assert s.telemetry_timeout_s == 0.25 and s.core.use_esc is True and s.flight.land_s == 30.0
    assert s.core.control_period_s == 0.002 and s.flight.takeoff_s == 2.0  # merged, not replaced
    s = load_settings(path, connect="udpout:127.0.0.1:16000", log_dir=Path("x"), gcs=None)
    assert s.connect == "udpout:127.0.0.1:16000" and s.log_dir == Path("x")
    assert s.gcs == "udpin:127.0.0.1:14550"  # a flag not given leaves the value


@pytest.mark.parametrize("text, field", [
    ("telemetry_timeout_s = -1", "telemetry_timeout_s"),
    ("resume_window_s = -1", "resume_window_s"),
    ("connect = \"tcp:1.2.3.4:5\"", "connect"),
    ("[core]\ncontrol_period_s = 0", "core.control_period_s"),
    ("[core]\nallocator = \"magic\"", "core.allocator"),
    ("[flight]\ntakeoff_s = 30.0\nland_s = 20.0", "flight"),
    ("colour = \"red\"", "colour"),
    ("[core.observer]\nlambda = 3", "core.observer.lambda"),
    # a control period of 1e-12 s was a MemoryError, a timeout of 1e-9 s a spinning daemon
    ("[core]\ncontrol_period_s = 1e-12", "core.control_period_s"),
    ("telemetry_timeout_s = 1e-9", "telemetry_timeout_s"),
    ("heartbeat_period_s = 1e-9", "heartbeat_period_s"),
    ("[flight]\nland_s = inf", "flight.land_s"),
    ("clock_jump_tolerance_s = nan", "clock_jump_tolerance_s"),
    ("clock_reboot_samples = 1", "clock_reboot_samples"),
    ("gcs_profile = \"modem\"", "gcs_profile"),
])
def test_invalid_values_name_the_field(tmp_path, text, field):
    with pytest.raises(ConfigError) as err:
        load_settings(write(tmp_path, text))
    assert f"  {field}" in str(err.value)


def test_environment_errors_name_the_field(monkeypatch):
    monkeypatch.setenv("FTC_CORE__USE_ESC", "perhaps")
    with pytest.raises(ConfigError, match="core.use_esc"):
        load_settings()


def test_ftc_run_exits_2_with_the_field_named(tmp_path, capsys):
    assert main(["run", "--config", str(write(tmp_path, "[core]\nuse_esc = 3"))]) == 2
    err = capsys.readouterr().err
    assert "core.use_esc" in err and "invalid configuration" in err
    assert main(["run", "--config", str(tmp_path / "missing.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["run", "--config", str(write(tmp_path, "this is = = not toml"))]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    for text, field in (("[core]\ncontrol_period_s = 1e-12", "core.control_period_s"),
                        ("telemetry_timeout_s = 1e-9", "telemetry_timeout_s"),
                        ("[flight]\nland_s = inf", "flight.land_s")):
        assert main(["run", "--config", str(write(tmp_path, text))]) == 2
        assert f"  {field}" in capsys.readouterr().err
    assert main(["run", "--connect", "udpout:127.0.0.1"]) == 2
    assert "connect" in capsys.readouterr().err
    assert main(["run", "--config", str(write(tmp_path, "airframe = \"no_such_frame\""))]) == 2
    assert "no_such_frame" in capsys.readouterr().err
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert main(["run", "--connect", "udpout:127.0.0.1:9", "--log-dir", str(blocker / "logs")]) == 2
    assert "cannot write the logs" in capsys.readouterr().err


def test_rt_priority_setting_and_refusal_is_a_warning_not_a_failure(monkeypatch, capsys):
    import os

    from ftc_service.runtime.daemon import scheduler_name
    from ftc_service.runtime.daemon_cli import take_rt_priority

    assert load_settings().rt_priority == 0
    monkeypatch.setenv("FTC_RT_PRIORITY", "10")
    assert load_settings().rt_priority == 10
    monkeypatch.setenv("FTC_RT_PRIORITY", "100")
    with pytest.raises(ConfigError, match="rt_priority"):
        load_settings()

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    assert take_rt_priority(10) is False
    err = capsys.readouterr().err
    assert "cannot take SCHED_FIFO priority 10 (Operation not permitted)" in err and "CAP_SYS_NICE" in err
    from ftc_service.runtime.daemon_cli import request_rt_priority

    note = request_rt_priority(10)  # what goes into the stopped event as scheduler_note
    assert note.startswith("cannot take SCHED_FIFO priority 10 (Operation not permitted)")
    assert "WITHOUT real-time priority" in note and note in capsys.readouterr().err
    assert scheduler_name() == "other"  # this test process: the normal scheduler


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0, reason="taking SCHED_FIFO needs root here")
def test_rt_priority_is_taken_when_permitted():
    import subprocess
    import sys

    code = ("from ftc_service.runtime.daemon_cli import take_rt_priority; from ftc_service.runtime.daemon import "
            "scheduler_name; print(take_rt_priority(5), scheduler_name())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ["True", "fifo:5"], out.stderr


def test_a_gcs_port_that_cannot_be_opened_exits_2_and_closes_the_vehicle_link(tmp_path, monkeypatch, capsys):
    # the vehicle link, opened first, was left open when the GCS link failed to open
    import socket

    from ftc_link.transport import UdpTransport

    opened = []
    real_open = UdpTransport.open.__func__

    async def recording_open(cls, endpoint, peer_timeout_s=10.0, signing_key=None):
        link = await real_open(cls, endpoint, peer_timeout_s, signing_key)
        opened.append(link)
        return link

    monkeypatch.setattr(UdpTransport, "open", classmethod(recording_open))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        assert main(["run", "--connect", "udpout:127.0.0.1:9", "--gcs", f"udpin:127.0.0.1:{port}",
                     "--log-dir", str(tmp_path / "logs")]) == 2
    assert "cannot open udpin:127.0.0.1" in capsys.readouterr().err
    assert len(opened) == 1 and opened[0]._inbox._closed
