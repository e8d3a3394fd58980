"""Process wiring shared by ``ftc demo``, ``ftc bench loop`` and the end-to-end tests.

Starts ``ftc sitl``, ``ftc run`` and ``ftc inject`` as separate processes of the same
interpreter on loopback, each with its stdout/stderr in a file of the run directory,
and stops them cleanly (SIGTERM, then SIGKILL after a bound). The SITL binds port 0
and reports the port the OS gave it, so no port is guessed.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

__all__ = [
    "Proc", "RigError", "ftc_argv", "spawn", "stop_all", "wait_for_listen_port", "wait_for_vehicle", "write_toml",
]

_LISTENING = re.compile(r"listening on udpin:([0-9.]+):(\d+)")


class RigError(RuntimeError):
    """A process of the rig did not start or stop as it should (the message says which)."""


def ftc_argv(*args: str) -> list[str]:
    """The command line of ``ftc ARGS`` with this interpreter."""
    return [sys.executable, "-m", "ftc_service.cli", *args]


@dataclass
class Proc:
    """One process of the rig, its output files and exit code."""

    name: str
    argv: list[str]
    popen: subprocess.Popen
    stdout_path: Path
    stderr_path: Path
    started_s: float = field(default_factory=time.monotonic)

    def poll(self) -> int | None:
        return self.popen.poll()

    def wait(self, timeout_s: float) -> int | None:
        """Wait up to ``timeout_s``; the exit code, or None if still running."""
        try:
            return self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, wait up to ``timeout_s``, then SIGKILL; the exit code."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            if self.wait(timeout_s) is None:
                self.popen.kill()
                self.popen.wait(timeout=timeout_s)
        return self.popen.returncode

    def stderr(self) -> str:
        return self.stderr_path.read_text(encoding="utf-8", errors="replace")

    def stdout(self) -> str:
        return self.stdout_path.read_text(encoding="utf-8", errors="replace")


def spawn(name: str, argv: list[str], run_dir: Path, env: dict[str, str] | None = None) -> Proc:
    """Start ``argv`` with its output in ``run_dir/NAME.out`` and ``NAME.err``."""
    out, err = run_dir / f"{name}.out", run_dir / f"{name}.err"
    with out.open("wb") as fo, err.open("wb") as fe:
        popen = subprocess.Popen(argv, stdout=fo, stderr=fe, stdin=subprocess.DEVNULL,
                                 env={**os.environ, **(env or {})}, cwd=run_dir)
    return Proc(name, argv, popen, out, err)


def wait_for_listen_port(proc: Proc, timeout_s: float = 30.0, pattern: re.Pattern[str] = _LISTENING) -> int:
    """The UDP port a ``ftc sitl --listen udpin:HOST:0`` reported on stderr (group 2 of ``pattern``)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        match = pattern.search(proc.stderr())
        if match:
            return int(match.group(2))
        if proc.poll() is not None:
            raise RigError(f"{proc.name} exited with code {proc.popen.returncode} before listening:\n"
                           f"{proc.stderr()[-2000:]}")
        time.sleep(0.02)
    proc.stop()
    raise RigError(f"{proc.name} did not report its port within {timeout_s} s")


def wait_for_vehicle(proc: Proc, port: int, key_file: Path | None = None, timeout_s: float = 60.0) -> float:
    """Wait until the vehicle ``proc`` on ``udpin:127.0.0.1:PORT`` answers a HEARTBEAT; the wall s it took.

    A ground station's HEARTBEAT goes out every 0.25 s (signed with ``key_file``'s
    passphrase if given, as the vehicle's link wants) until any message comes back, the
    SITL's HEARTBEAT and telemetry for a new peer. :class:`RigError` if none comes within
    ``timeout_s`` or the process exits first.
    """
    import asyncio

    return asyncio.run(_probe_vehicle(proc, port, key_file, timeout_s))


async def _probe_vehicle(proc: Proc, port: int, key_file: Path | None, timeout_s: float) -> float:
    import asyncio

    from pymavlink.dialects.v20 import common as mav

    from ftc_link.endpoint import parse_endpoint
    from ftc_link.framing import is_display_only, pack_next
    from ftc_link.signing import load_key_file
    from ftc_link.transport import open_transport

    t0 = time.monotonic()
    key = load_key_file(key_file) if key_file is not None else None
    link = await open_transport(parse_endpoint(f"udpout:127.0.0.1:{port}"), signing_key=key)
    packer = mav.MAVLink(None, srcSystem=255, srcComponent=mav.MAV_COMP_ID_MISSIONPLANNER)
    beat = packer.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
    try:
        while time.monotonic() - t0 < timeout_s:
            if proc.poll() is not None:
                raise RigError(f"{proc.name} exited with code {proc.popen.returncode} before it answered:\n"
                               f"{proc.stderr()[-2000:]}")
            link.send_nowait(pack_next(packer, beat))
            try:
                msg = await asyncio.wait_for(link.recv(), 0.25)
            except asyncio.TimeoutError:
                continue
            if not is_display_only(msg):
                return time.monotonic() - t0
    finally:
        link.close()
    raise RigError(f"{proc.name} listens on udpin:127.0.0.1:{port} but did not answer a HEARTBEAT within "
                   f"{timeout_s:g} s (see {proc.stderr_path})")


def write_toml(path: Path, data: dict[str, Any]) -> Path:
    """Write ``data`` (None values left out) as a TOML file."""
    def clean(obj: Any) -> Any:
        if isinstance(obj, dict):
            return {k: clean(v) for k, v in obj.items() if v is not None}
        if isinstance(obj, (list, tuple)):
            return [clean(v) for v in obj]
        if isinstance(obj, Path):
            return str(obj)
        return obj

    path.write_text(tomli_w.dumps(clean(data)), encoding="utf-8")
    return path


def stop_all(procs: list[Proc], timeout_s: float = 10.0) -> dict[str, int]:
    """Stop every process still running; their exit codes by name."""
    return {p.name: p.stop(timeout_s) for p in procs}
