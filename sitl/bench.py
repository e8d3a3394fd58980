"""``ftc bench plant``: cost of the plant's derivative (three ways), of a plant step, and
of a lockstep round trip over loopback. ``ftc bench flood``: how far a realtime SITL's
physics falls behind its wall-clock schedule while a third process floods its port.
One JSON document on stdout.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

__all__ = [
    "bench_derivative", "bench_flood_run", "bench_plant", "bench_roundtrip", "register", "run",
    "run_flood", "send_at_rate",
]


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    parser = subparsers.add_parser(
        "plant", help="plant speed (derivative: python / numpy / numba; steps; lockstep round trip)",
        description="Measure the SITL plant: the derivative written in plain Python floats, "
        "vectorised numpy and numba; the plant flying the paper scenario's duration at the "
        "default step; and a lockstep round trip (motor command in, sensor messages out) "
        "against `ftc sitl --lockstep` in a separate process over loopback.")
    parser.add_argument("--duration", type=float, default=75.0, help="simulated seconds to fly [%(default)s]")
    parser.add_argument("--step", type=float, help="integration step (s) (default: PlantConfig's)")
    parser.add_argument("--roundtrips", type=int, default=3000, help="lockstep commands to time [%(default)s]")
    parser.add_argument("--no-roundtrip", action="store_true", help="skip the round-trip measurement")
    parser.set_defaults(func=run)
    flood = subparsers.add_parser(
        "flood", help="realtime SITL under a datagram flood: physics lag behind the wall clock",
        description="Run `ftc sitl --realtime` with a controller commanding it at the control rate, "
        "once quiet and once while a third sender floods its port (garbage, foreign heartbeats, "
        "parameter requests, refused motor commands); report the SITL's max_lag_ms (how late the "
        "physics ran behind its schedule at worst), flood_dropped and kernel_dropped.")
    flood.add_argument("--rate", type=float, default=4000.0, help="flood datagrams per second [%(default)s]")
    flood.add_argument("--seconds", type=float, default=5.0, help="length of each run (wall s) [%(default)s]")
    flood.set_defaults(func=run_flood)


def _per_call_us(fn, calls: int, batch: int = 50) -> dict:
    import numpy as np

    samples = []
    for _ in range(max(1, calls // batch)):
        t0 = time.perf_counter_ns()
        for _ in range(batch):
            fn()
        samples.append((time.perf_counter_ns() - t0) / batch / 1e3)
    return {"median_us": round(float(np.median(samples)), 3), "p99_us": round(float(np.percentile(samples, 99)), 3)}


def bench_derivative(plant, calls: int = 20000) -> dict:
    """Time one derivative evaluation in each of the three formulations."""
    import numpy as np

    from sitl import physics as ph

    x = plant.state_vector()
    args = (x, plant.block.mot, plant.block.geo, plant.block.prm, np.zeros(3), False)
    out = np.zeros(len(x))
    lists = [list(map(float, a)) if isinstance(a, np.ndarray) else a for a in args]
    out_list = [0.0] * len(x)
    py: Callable[..., None] = ph.derivative.py_func  # the undecorated Python function
    result = {
        "python_floats": _per_call_us(lambda: py(*lists, out_list), calls // 10),
        "numpy_vectorised": _per_call_us(lambda: ph.derivative_numpy(*args), calls // 10),
        "numba_called_from_python": _per_call_us(lambda: ph.derivative(*args, out), calls),
    }
    # inside the compiled RK4 loop there is no call overhead: 4 evaluations per substep
    xs = x.copy()
    n = 20000
    t0 = time.perf_counter_ns()
    ph.integrate(xs, plant.block.mot, plant.block.geo, plant.block.prm, np.zeros(3), 1e-4, n, False,
                 plant.block.work)
    result["numba_inside_rk4_loop"] = {"median_us": round((time.perf_counter_ns() - t0) / n / 4 / 1e3, 3)}
    return result


def bench_plant(duration_s: float, step_s: float | None) -> dict:
    """Fly ``duration_s`` with a constant command (take-off and climb), sensing every period."""
    import numpy as np

    from sitl.plant import Plant, PlantConfig

    config = PlantConfig() if step_s is None else PlantConfig(integration_step_s=step_s)
    plant = Plant("coax_octo_paper", config, seed=1)
    af = plant.airframe
    command = np.full(af.n_motors, 1.02 * af.hover_thrust_n / af.max_thrust_n)
    period = 0.005
    plant.set_command(command)
    plant.advance(period)
    plant.sense()
    periods = round(duration_s / period)
    t0 = time.perf_counter()
    for _ in range(periods):
        plant.set_command(command)
        plant.advance(period)
        plant.sense()
    wall = time.perf_counter() - t0
    substeps = periods * round(period / config.integration_step_s)
    return {"integration_step_s": config.integration_step_s, "control_period_s": period,
            "sim_time_s": duration_s, "wall_time_s": round(wall, 4),
            "realtime_factor": round(duration_s / wall, 1),
            "us_per_control_period": round(wall / periods * 1e6, 2),
            "us_per_rk4_substep_amortised": round(wall / substeps * 1e6, 3),
            "crashed": plant.crashed}


def bench_roundtrip(commands: int) -> dict:
    """Median and p99 of command-in / ATTITUDE-out against `ftc sitl --lockstep`."""
    import socket

    import numpy as np
    from pymavlink.dialects.v20 import common as mav

    proc = subprocess.Popen([sys.executable, "-m", "sitl.cli", "--lockstep", "--listen", "udpin:127.0.0.1:0"],
                            stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None  # stderr=PIPE
    try:
        line = proc.stderr.readline()
        if "listening on udpin:" not in line:
            raise RuntimeError(f"ftc sitl did not start: {line.strip()}")
        port = int(line.split("listening on udpin:")[1].split()[0].rsplit(":", 1)[1])
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.connect(("127.0.0.1", port))
        sock.settimeout(5.0)
        link = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        sock.send(link.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(link))
        time.sleep(0.2)
        sock.setblocking(False)
        try:
            while True:
                sock.recv(65535)
        except BlockingIOError:
            pass
        sock.settimeout(5.0)
        rtt = _round_trips_us(sock, link, commands)
        time.sleep(0.05)
        sitl_side = _sitl_side_stats(sock, link)
        return {"commands": commands, "median_us": round(float(np.median(rtt)), 1),
                "p99_us": round(float(np.percentile(rtt, 99)), 1),
                "sitl_side_median_us": sitl_side.get("STAT_RT_MED_US"),
                "sitl_side_p99_us": sitl_side.get("STAT_RT_P99_US"),
                "note": "client sends SET_ACTUATOR_CONTROL_TARGET, waits for the new ATTITUDE; "
                        "sitl_side = receive to last send inside ftc sitl"}
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()


def _round_trips_us(sock, link, commands: int):
    """``commands`` times: send a SET_ACTUATOR_CONTROL_TARGET, wait for the next ATTITUDE; the times (us)."""
    import numpy as np
    from pymavlink.dialects.v20 import common as mav
    from ftc_link.dialect import ACTUATOR_SLOTS
    from ftc_link.wire import MAGIC_V2, msg_id

    command = link.set_actuator_control_target_encode(0, 0, 1, 1, [0.45] * ACTUATOR_SLOTS).pack(link)
    rtt = np.zeros(commands)
    for k in range(commands):
        t0 = time.perf_counter_ns()
        sock.send(command)
        while True:  # ATTITUDE (id 30) goes out last in each frame, every control period
            data = sock.recv(65535)
            if data[0] == MAGIC_V2 and msg_id(data) == mav.MAVLINK_MSG_ID_ATTITUDE:
                break
        rtt[k] = (time.perf_counter_ns() - t0) / 1e3
    return rtt


def _sitl_side_stats(sock, link) -> dict:
    """The SITL's own round-trip statistics (its STAT_RT_MED_US and STAT_RT_P99_US parameters), those that answer."""
    sitl_side = {}
    for name in ("STAT_RT_MED_US", "STAT_RT_P99_US"):
        sock.send(link.param_request_read_encode(1, 1, name.encode(), -1).pack(link))
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and name not in sitl_side:
            try:
                data = sock.recv(65535)
            except (TimeoutError, BlockingIOError):
                continue
            link.buf, link.buf_index = bytearray(), 0
            for m in link.parse_buffer(data) or []:
                if m.get_type() == "PARAM_VALUE" and m.param_id == name:
                    sitl_side[name] = round(m.param_value, 1)
    return sitl_side


def _start_sitl(*extra: str):
    proc = subprocess.Popen([sys.executable, "-m", "sitl.cli", "--listen", "udpin:127.0.0.1:0", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None  # stderr=PIPE
    line = proc.stderr.readline()
    if "listening on udpin:" not in line:
        proc.kill()
        raise RuntimeError(f"ftc sitl did not start: {line.strip()}")
    return proc, int(line.split("listening on udpin:")[1].split()[0].rsplit(":", 1)[1])


def _flood_packets(count: int) -> list[bytes]:
    """A mix of what a flood may carry: garbage, foreign heartbeats, parameter requests
    (each answered), motor commands from another system (refused)."""
    import random

    from pymavlink.dialects.v20 import common as mav

    from ftc_link.dialect import ACTUATOR_SLOTS

    rng = random.Random(7)
    other = mav.MAVLink(None, srcSystem=77, srcComponent=1)
    kinds = [
        lambda: bytes(rng.randrange(256) for _ in range(40)).replace(b"\xfd", b"\0").replace(b"\xfe", b"\0"),
        lambda: other.heartbeat_encode(6, 8, 0, 0, 0).pack(other),
        lambda: other.param_request_read_encode(1, 1, b"SITL_TIME_S", -1).pack(other),
        lambda: other.set_actuator_control_target_encode(0, 0, 1, 1, [0.0] * ACTUATOR_SLOTS).pack(other),
    ]
    return [kinds[k % len(kinds)]() for k in range(count)]


def send_at_rate(addr: tuple[str, int], packets: list[bytes], rate: float, stop, sent: dict,
                 key: str = "sent", repeat: bool = False, tick_s: float = 0.005) -> None:
    """Send ``packets`` to ``addr`` at ``rate`` datagrams/s from one socket of its own, in
    bursts every ``tick_s`` (a sleeping sender keeps the rate on a loaded machine), until
    ``stop`` (a ``threading.Event``) is set or, without ``repeat``, every packet is sent
    once. ``sent[key]`` counts the datagrams handed to the OS so far (send errors, e.g. an
    ICMP error from a closed port, are ignored: the datagram is counted as sent)."""
    per_tick = rate * tick_s
    owed = 0.0
    n = len(packets)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.connect(addr)
        next_t = time.monotonic()
        k = 0
        while not stop.is_set() and (repeat or k < n):
            owed += per_tick
            while owed >= 1.0 and (repeat or k < n):
                try:
                    sock.send(packets[k % n])
                except OSError:
                    pass
                k += 1
                owed -= 1.0
            sent[key] = k
            next_t += tick_s
            time.sleep(max(0.0, next_t - time.monotonic()))


def bench_flood_run(rate: float, seconds: float, period_s: float = 0.005) -> dict:
    """One realtime SITL run with a controller at 1/period_s and a flood of ``rate`` datagrams/s."""
    import json as json_
    import threading

    from pymavlink.dialects.v20 import common as mav

    from ftc_link.dialect import ACTUATOR_SLOTS

    proc, port = _start_sitl("--realtime", "--json", "--stop-at", repr(seconds + 1.5),
                             "--control-period", repr(period_s))
    stop = threading.Event()
    sent = {"flood": 0, "commands": 0}

    def controller() -> None:
        link = mav.MAVLink(None, srcSystem=1, srcComponent=191)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.connect(("127.0.0.1", port))
            next_t = time.monotonic()
            while not stop.is_set():
                try:
                    sock.send(link.set_actuator_control_target_encode(0, 0, 1, 1, [0.3] * ACTUATOR_SLOTS).pack(link))
                    sent["commands"] += 1
                except OSError:  # the SITL has stopped
                    pass
                next_t += period_s
                time.sleep(max(0.0, next_t - time.monotonic()))

    threads = [threading.Thread(target=controller, daemon=True)]
    try:
        threads[0].start()
        time.sleep(1.0)  # the controller attaches and the plant is warm before the flood
        if rate > 0:
            threads.append(threading.Thread(target=send_at_rate, daemon=True,
                                            args=(("127.0.0.1", port), _flood_packets(400), rate, stop, sent,
                                                  "flood", True)))
            threads[-1].start()
        t0 = time.monotonic()
        try:
            out, _ = proc.communicate(timeout=seconds + 30.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        wall = time.monotonic() - t0
    finally:
        stop.set()
        for t in threads:
            t.join(5.0)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    summary = json_.loads(out.strip().splitlines()[-1])
    return {"flood_rate_per_s": rate, "flood_sent": sent["flood"],
            "flood_rate_achieved_per_s": round(sent["flood"] / wall, 1),
            "commands_sent": sent["commands"], "max_lag_ms": summary["max_lag_ms"],
            "late_steps": summary["late_steps"], "steps": round(summary["t_s"] / period_s),
            "control_period_ms": period_s * 1e3,
            "datagrams_seen": summary["datagrams"], "flood_dropped": summary["flood_dropped"],
            "kernel_dropped": summary["kernel_dropped"], "malformed": summary["malformed"],
            "motor_commands": summary["motor_commands"],
            "motor_commands_refused": summary["motor_commands_refused"], "sim_t_s": summary["t_s"]}


def run_flood(args: argparse.Namespace) -> int:
    if not (args.rate >= 0 and 0 < args.seconds <= 600):
        print("ftc bench flood: --rate must be >= 0 and --seconds in (0, 600]", file=sys.stderr)
        return 2
    print("ftc bench flood: quiet run...", file=sys.stderr)
    result: dict[str, Any] = {"quiet": bench_flood_run(0.0, args.seconds)}
    print(f"ftc bench flood: flood of {args.rate:g} datagrams/s...", file=sys.stderr)
    result["flood"] = bench_flood_run(args.rate, args.seconds)
    result["note"] = ("max_lag_ms: worst lateness of a realtime physics step behind its wall-clock "
                      "schedule, inside the SITL; late_steps: steps later than one control period; the "
                      "quiet run is the same machine without the flood")
    print(json.dumps(result, indent=2))
    return 0


def run(args: argparse.Namespace) -> int:
    from sitl.plant import Plant

    print("ftc bench plant: derivative...", file=sys.stderr)
    plant = Plant("coax_octo_paper", seed=1)
    plant.place([0.0, 0.0, -1.0], rates_rad_s=(0.1, -0.2, 0.05), omega_rad_s=[plant.airframe.hover_speed_rad_s] * plant.airframe.n_motors)
    plant.set_command([0.4] * plant.airframe.n_motors)
    result = {"derivative": bench_derivative(plant)}
    print("ftc bench plant: plant steps...", file=sys.stderr)
    result["plant"] = bench_plant(args.duration, args.step)
    if not args.no_roundtrip:
        print("ftc bench plant: lockstep round trip...", file=sys.stderr)
        result["lockstep_roundtrip"] = bench_roundtrip(args.roundtrips)
    print(json.dumps(result, indent=2))
    return 0
