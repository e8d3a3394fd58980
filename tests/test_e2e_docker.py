"""The Docker rig without Docker: docker-compose.yml and the Dockerfile are checked against
the CLI, then the compose commands run as plain processes (fast feedback without an engine;
tests/docker/check.sh builds and flies them with a real one).

Each service's command must parse with ``ftc``'s own parser, the addresses must agree
(the daemon and the injector talk to the ``sitl`` service's listen port), and the
commands, with only the addresses and the log volume mapped to this host, must fly the
paper's flight to the same four correct isolations.
"""

from __future__ import annotations

import os
import re
import shlex
from pathlib import Path

import pytest
import yaml

from ftc_service.cli import build_parser
from ftc_service.runtime.config import load_settings
from ftc_service.control.events import read_events
from ftc_service.harness.rig import ftc_argv, spawn, stop_all, wait_for_listen_port

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]


def compose() -> dict:
    """docker-compose.yml with every ``${VAR:-default}`` at its default, as compose reads it."""
    text = (ROOT / "docker-compose.yml").read_text(encoding="utf-8")
    return yaml.safe_load(re.sub(r"\$\{[A-Z0-9_]+:-([^}]*)\}", r"\1", text))


def service_commands(name: str) -> list[list[str]]:
    """The ``ftc`` argument lists a service runs (one, or several joined by && under sh -c)."""
    svc = compose()["services"][name]
    if svc.get("entrypoint", [])[-2:] == ["sh", "-c"]:
        return [shlex.split(part)[1:] for part in svc["command"][0].split("&&")
                if shlex.split(part)[0] == "ftc"]
    return [list(svc["command"])]


def option(argv: list[str], flag: str) -> str:
    return argv[argv.index(flag) + 1]


def test_compose_commands_parse_and_agree_on_addresses(monkeypatch):
    doc = compose()
    assert set(doc["services"]) == {"keys", "sitl", "injector", "daemon"}
    assert "name" not in doc  # docker-compose 1.29 refuses a top-level name: (-p in the docs)
    parser = build_parser()
    (keys,) = service_commands("keys")
    (sitl,) = service_commands("sitl")
    (run,) = service_commands("daemon")
    injects = service_commands("injector")
    for argv in [keys, sitl, run, *injects]:
        args = parser.parse_args(argv)  # SystemExit (a failure) on any unknown or bad flag
        assert callable(args.func)
    assert sitl[0] == "sitl" and run[0] == "run" and {a[0] for a in injects} == {"inject"}
    listen = re.fullmatch(r"udpin:0\.0\.0\.0:(\d+)", option(sitl, "--listen"))
    assert listen, "the SITL must listen on all interfaces of its container"
    port = listen.group(1)
    assert option(run, "--connect") == f"udpout:sitl:{port}"
    assert all(option(a, "--connect") == f"udpout:sitl:{port}" for a in injects)
    assert f"{port}:{port}/udp" in doc["services"]["sitl"]["ports"]
    assert option(run, "--stop-at") == option(sitl, "--stop-at")
    # the injector finishes before the daemon flies: each command leaves at once (lead >= at)
    assert all(float(option(a, "--lead")) >= float(option(a, "--at")) for a in injects)
    assert doc["services"]["daemon"]["depends_on"]["injector"]["condition"] == "service_completed_successfully"
    # the vehicle link is signed: one key, written before the SITL starts, used by all three
    assert keys[0] == "keygen" and "--if-missing" in keys
    assert doc["services"]["sitl"]["depends_on"]["keys"]["condition"] == "service_completed_successfully"
    assert {option(a, "--signing-key-file") for a in [sitl, run, *injects]} == {keys[1]}
    # a service that names a file under /logs has the log volume there (the injector once had none)
    for name, svc in doc["services"].items():
        if any(a.startswith("/logs") for argv in service_commands(name) for a in argv):
            assert "./ftc-logs:/logs" in svc.get("volumes", []), name
    # the injector's shell runs through the entrypoint too, so it drops root like the others
    assert doc["services"]["injector"]["entrypoint"][0] == "octo-ftc-entrypoint"
    assert [int(option(a, "--motor")) for a in injects] == [6, 2, 4, 8]
    from sitl.scenario import load_scenario

    paper = load_scenario("paper-iros2015")
    assert [float(option(a, "--at")) for a in injects] == [f.t_s for f in paper.faults]
    env = doc["services"]["daemon"]["environment"]
    assert float(env["FTC_FLIGHT__TAKEOFF_S"]) == paper.flight.takeoff_s
    assert float(env["FTC_FLIGHT__LAND_S"]) == paper.flight.land_s
    # every FTC_ variable is a valid setting, and a real-time priority comes with the capability
    for key in [k for k in os.environ if k.startswith("FTC_")]:
        monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, str(value))
    if load_settings().rt_priority:
        assert "SYS_NICE" in doc["services"]["daemon"].get("cap_add", [])
        assert "cpu_rt_runtime" in doc["services"]["daemon"]  # a budget, where the host has RT groups


def test_dockerfile_installs_the_project_with_ftc_as_entrypoint():
    text = (ROOT / "Dockerfile").read_text(encoding="utf-8")
    assert re.search(r"^ARG BASE_IMAGE=python:3\.11-slim\s*$", text, re.M)
    assert re.search(r"^FROM \$\{BASE_IMAGE\}\s*$", text, re.M)
    assert re.search(r"python3 -m pip install /src", text)
    assert 'ENTRYPOINT ["octo-ftc-entrypoint", "ftc"]' in text
    assert re.search(r"^HEALTHCHECK .*octo-ftc-healthcheck", text, re.M)
    cmd = re.search(r"^CMD (\[.*\])\s*$", text, re.M)
    assert build_parser().parse_args(yaml.safe_load(cmd.group(1))).command == "demo"
    ignored = (ROOT / ".dockerignore").read_text(encoding="utf-8").split()
    assert ".git" in ignored and "tests" in ignored and ".venv" in ignored
    # the whole filtered context, not a list of package directories: a new package comes along
    assert re.search(r"^COPY \. /src\s*$", text, re.M)
    for needed in ("pyproject.toml", "README.md", "docker", "mixers", "sitl", "ftc_service"):
        assert needed not in ignored and (ROOT / needed).exists()


def test_healthcheck_follows_the_daemon_s_flight_log(tmp_path):
    """docker/healthcheck.py: healthy while ``ftc run``'s flight.tlog is fresh, unhealthy when
    it is stale or missing; any other process is healthy (nothing to check)."""
    import subprocess
    import sys
    import time

    script = ROOT / "docker" / "healthcheck.py"

    def health(pid: int) -> tuple[int, str]:
        env = {**os.environ, "OCTO_FTC_HEALTH_PID": str(pid), "OCTO_FTC_HEALTH_MAX_AGE_S": "5"}
        out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                             env=env, timeout=30)
        return out.returncode, out.stdout

    # a stand-in process whose command line reads like the daemon's, with --log-dir relative
    fake = tmp_path / "ftc"
    fake.write_text("import time\ntime.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, str(fake), "run", "--log-dir", "logs"], cwd=tmp_path)
    try:
        code, out = health(proc.pid)
        assert code == 1 and "no flight log" in out
        (tmp_path / "logs").mkdir()
        tlog = tmp_path / "logs" / "flight.tlog"
        tlog.write_bytes(b"")
        assert health(proc.pid)[0] == 0
        stale = time.time() - 30
        os.utime(tlog, (stale, stale))
        code, out = health(proc.pid)
        assert code == 1 and "last written" in out
    finally:
        proc.kill()
        proc.wait()
    code, out = health(os.getpid())  # pytest is not the daemon
    assert code == 0 and "not the daemon" in out


def test_compose_commands_fly_the_paper_flight_as_plain_processes(tmp_path):
    """The exact commands, with 0.0.0.0 -> 127.0.0.1, sitl -> 127.0.0.1, a free port, /logs -> tmp."""
    (keys,) = service_commands("keys")
    (sitl,) = service_commands("sitl")
    (run,) = service_commands("daemon")
    injects = service_commands("injector")
    port = option(sitl, "--listen").rsplit(":", 1)[1]

    def local(argv: list[str], new_port: str | None = None) -> list[str]:
        out = []
        for a in argv:
            a = a.replace("udpin:0.0.0.0:", "udpin:127.0.0.1:").replace("/logs", str(tmp_path))
            if new_port is not None:
                a = a.replace(f"udpout:sitl:{port}", f"udpout:127.0.0.1:{new_port}")
            out.append(a)
        return out

    sitl_local = local(sitl)
    sitl_local[sitl_local.index("--listen") + 1] = "udpin:127.0.0.1:0"  # a free port, not 14560
    env = {k: str(v) for k, v in compose()["services"]["daemon"]["environment"].items()}
    keygen = spawn("keys", ftc_argv(*local(keys)), tmp_path)
    assert keygen.wait(60.0) == 0, keygen.stderr()
    procs = [spawn("sitl", ftc_argv(*sitl_local), tmp_path)]
    try:
        bound = str(wait_for_listen_port(procs[0]))
        for k, argv in enumerate(injects):
            proc = spawn(f"inject-{k}", ftc_argv(*local(argv, bound)), tmp_path)
            procs.append(proc)
            assert proc.wait(60.0) == 0, proc.stderr()
        gcs_free = [a if not a.startswith("udpout:host.docker.internal") else "udpout:127.0.0.1:9"
                    for a in local(run, bound)]  # the discard port: nobody listens
        daemon = spawn("daemon", ftc_argv(*gcs_free), tmp_path, env=env)
        procs.append(daemon)
        assert daemon.wait(120.0) == 0, daemon.stderr()
        assert procs[0].wait(20.0) == 0, procs[0].stderr()
    finally:
        stop_all(procs)
    events = read_events(tmp_path / "daemon" / "events.jsonl")
    iso = [(e["motor"], e["source"]) for e in events if e["kind"] == "fault_isolated"]
    assert [m for m, _ in iso] == [6, 2, 4, 8]
    truth = read_events(tmp_path / "sitl" / "truth.jsonl")
    assert not any(r["kind"] == "crash" for r in truth)
    assert [r["motor"] for r in truth if r["kind"] == "fault_injected"] == [6, 2, 4, 8]
    assert any(e["kind"] == "landed" for e in events)
    stopped = [e for e in events if e["kind"] == "stopped"][-1]
    assert stopped["vehicle_signed"] and stopped["vehicle_unsigned"] == 0
