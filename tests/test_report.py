"""``ftc report``: the figures of a flight and of a campaign, report.html, and a real browser's view."""

from __future__ import annotations

import base64
import json
import re
import shutil
import struct
import subprocess

import pytest

from ftc_service import cli
from ftc_service.offline.campaign_results import write_results
from ftc_service.harness.simulate import run_simulation
from ftc_service.offline.report_campaign import CAMPAIGN_FIGURE_PX
from ftc_service.offline.report_flight import FIGURE_PX, FLIGHT_FIGURES
from ftc_service.runtime.series import read_series, series_columns

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC and data[12:16] == b"IHDR", f"{path.name} is not a PNG"
    return struct.unpack(">II", data[16:24])


def browser():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


def open_in_browser(html_path, tmp_path):
    """(DOM dump, screenshot path) from headless chromium; skip where no browser can be installed."""
    exe = browser()
    if exe is None:
        pytest.skip("no chromium on this machine (.ci/run installs Debian's chromium with apt where it can)")
    common = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              f"--user-data-dir={tmp_path / 'chromium-profile'}"]
    shot = tmp_path / f"{html_path.parent.name}-screenshot.png"
    dom = subprocess.run([*common, "--dump-dom", html_path.as_uri()], capture_output=True, text=True, timeout=60)
    subprocess.run([*common, f"--screenshot={shot}", "--window-size=1280,2000", html_path.as_uri()],
                   capture_output=True, timeout=60)
    assert dom.returncode == 0, dom.stderr[-2000:]
    return dom.stdout, shot


def check_page(html_path, figures, tmp_path, numbers):
    text = html_path.read_text()
    for name in figures:
        b64 = base64.b64encode((html_path.parent / name).read_bytes()).decode()
        assert f"data:image/png;base64,{b64}" in text, f"{name} is not embedded"
    assert "src=\"http" not in text and "<link" not in text  # self-contained
    dom, shot = open_in_browser(html_path, tmp_path)
    loaded = re.findall(r'<img [^>]*data-file="([^"]+)"[^>]*data-loaded="([^"]*)"|'
                        r'<img [^>]*data-loaded="([^"]*)"[^>]*data-file="([^"]+)"', dom)
    states = {(m[0] or m[3]): (m[1] or m[2]) for m in loaded}
    assert states == {name: "1" for name in figures}, states
    assert f'data-images-loaded="{len(figures)}"' in dom
    for value in numbers:
        assert value in dom, f"{value} is not shown"
    w, h = png_size(shot)
    assert (w, h) == (1280, 2000)


@pytest.mark.e2e
def test_flight_report_of_a_shipped_scenario(tmp_path):
    run_dir = tmp_path / "paper"
    summary = run_simulation("paper-iros2015", run_dir)
    cols, meta = read_series(run_dir)
    assert list(cols) == series_columns(8) and meta["rate_hz"] == 100.0
    assert meta["rate_threshold_rad_s"] == [0.2, 0.2, 0.8]
    assert len(cols["t_s"]) == 7500 and cols["failed"][-1] == "2 4 6 8"
    assert set(cols["mode"]) >= {"ground", "takeoff", "hover", "landed"}
    out = tmp_path / "report"
    assert cli.main(["report", str(run_dir), "--out", str(out)]) == 0
    for name in FLIGHT_FIGURES:
        assert png_size(out / name) == FIGURE_PX
    latency = f"{summary['faults'][0]['latency_s']:.4g}"
    check_page(out / "report.html", FLIGHT_FIGURES, tmp_path, [latency, "33.73", "yaw_sacrificed" if
                                                                 "yaw_sacrificed" in summary["modes"] else "hover"])


@pytest.mark.e2e
def test_campaign_report(tmp_path, capsys):
    d = tmp_path / "campaign"
    d.mkdir()

    def line(det, seq, survived, lat):
        return {"id": f"{det}-{seq}", "detector": det, "airframe": "coax_octo_paper", "seed": 1,
                "esc_telemetry_hz": 100.0, "sequence": list(seq), "status": "controllable", "gap_s": None,
                "type": "off", "survived": survived, "false_alarms": 0, "wrong_isolations": 0,
                "faults": [{"motor": m, "latency_s": lat, "correct": lat is not None} for m in seq]}
    write_results(d / "results.jsonl", [line("octo", (6,), True, 0.0325), line("octo", (2, 6), True, 0.0525),
                                        line("none", (6,), False, None), line("none", (2, 6), False, None)])
    assert cli.main(["report", str(d), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["kind"] == "campaign" and doc["by_detector"]["none"]["missed"] == 3
    for name, size in CAMPAIGN_FIGURE_PX.items():
        assert png_size(d / name) == size
    check_page(d / "report.html", list(CAMPAIGN_FIGURE_PX), tmp_path, ["0.0525", "0/1", "1/1"])


def test_report_of_a_directory_without_a_flight_or_campaign_is_a_clear_error(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path)]) == 2
    assert "neither a flight" in capsys.readouterr().err


def test_the_daemon_records_the_series_and_its_log_dir_makes_a_report(tmp_path):
    import asyncio

    from test_daemon_loop import start

    async def main():
        daemon, task, vehicle, _ = await start(tmp_path)
        vehicle.plant.schedule_fault(3.0, 6, "off")
        await vehicle.fly(800)  # 4 s of 5 ms periods
        daemon.request_stop("test")
        assert await asyncio.wait_for(task, 5) == 0

    asyncio.run(main())
    cols, meta = read_series(tmp_path)
    assert 395 <= len(cols["t_s"]) <= 401  # 100 Hz of vehicle time
    assert abs(float(cols["t_s"][1] - cols["t_s"][0]) - 0.01) < 1e-6
    assert cols["failed"][0] == "" and cols["failed"][-1] == "6" and "takeoff" in cols["mode"]
    assert meta["angle_threshold_rad"] == [0.05, 0.05, 0.3]
    after = cols["t_s"] > 3.2
    assert (cols["u6"][after] == 0.0).all() and (cols["u1"][after] > 0.0).all()
    assert cli.main(["report", str(tmp_path)]) == 0  # events + series, no plant truth: still every figure
    for name in FLIGHT_FIGURES:
        assert png_size(tmp_path / name) == FIGURE_PX
