#!/usr/bin/env python3
"""Docker HEALTHCHECK of the octo-ftc image (docs/daemon.md, "Docker").

A container whose main process is the daemon (``ftc run``) is healthy while its flight
log ``flight.tlog`` was written in the last OCTO_FTC_HEALTH_MAX_AGE_S seconds (default
5): the daemon flushes it every control period and at every HEARTBEAT (each
``heartbeat_period_s``, 1 s by default), also while it waits for telemetry, so a stale
file means its event loop has stopped. Any other command (``ftc demo``, ``ftc sitl``, an
injector) has nothing to check here and is healthy while it runs.
Exit 0 healthy, 1 unhealthy (docker's convention); one line on stdout says why.
"""

from __future__ import annotations

import os
import sys
import time
import tomllib
from pathlib import Path


def option(args: list[str], flag: str) -> str | None:
    """The value of ``--flag VALUE`` or ``--flag=VALUE`` in ``args`` (the last one wins)."""
    value = None
    for k, arg in enumerate(args):
        if arg == flag and k + 1 < len(args):
            value = args[k + 1]
        elif arg.startswith(flag + "="):
            value = arg.split("=", 1)[1]
    return value


def daemon_log_dir(proc: Path) -> Path | None:
    """The log directory of the ``ftc run`` process at ``/proc/PID``; None if it is not one."""
    argv = proc.joinpath("cmdline").read_bytes().decode(errors="replace").split("\0")
    starts = [k for k, a in enumerate(argv[:-1]) if os.path.basename(a) == "ftc" and argv[k + 1] == "run"]
    if not starts:
        return None
    args = argv[starts[0] + 2:]
    # the daemon runs as another user: without CAP_SYS_PTRACE its environ and cwd are not
    # readable, but a probe started by docker exec has the container's environment and
    # working directory, which the daemon started with
    try:
        environ = dict(item.split("=", 1) for item in
                       proc.joinpath("environ").read_bytes().decode(errors="replace").split("\0")
                       if "=" in item)
    except OSError:
        environ = dict(os.environ)
    try:
        cwd = Path(os.readlink(proc / "cwd"))
    except OSError:
        cwd = Path.cwd()
    log_dir = option(args, "--log-dir") or environ.get("FTC_LOG_DIR")
    config = option(args, "--config")
    if log_dir is None and config is not None:
        try:
            log_dir = tomllib.loads((cwd / config).read_text(encoding="utf-8")).get("log_dir")
        except (OSError, tomllib.TOMLDecodeError):
            log_dir = None
    return cwd / (log_dir or "ftc-logs")


def main() -> int:
    pid = os.environ.get("OCTO_FTC_HEALTH_PID", "1")
    max_age_s = float(os.environ.get("OCTO_FTC_HEALTH_MAX_AGE_S", "5"))
    try:
        log_dir = daemon_log_dir(Path("/proc") / pid)
    except OSError as err:
        print(f"unhealthy: cannot inspect process {pid}: {err}")
        return 1
    if log_dir is None:
        print(f"healthy: process {pid} is not the daemon (ftc run), nothing to check")
        return 0
    tlog = log_dir / "flight.tlog"
    try:
        age_s = time.time() - tlog.stat().st_mtime
    except OSError as err:
        print(f"unhealthy: no flight log {tlog}: {err.strerror or err}")
        return 1
    if age_s > max_age_s:
        print(f"unhealthy: {tlog} last written {age_s:.1f} s ago (> {max_age_s:g} s)")
        return 1
    print(f"healthy: {tlog} written {age_s:.1f} s ago")
    return 0


if __name__ == "__main__":
    sys.exit(main())
