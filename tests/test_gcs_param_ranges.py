"""The daemon's parameters mean what they say: every settable one has a closed range, a
set outside it is refused (the old value back, a STATUSTEXT naming the range), a set
inside it changes the vehicle's behaviour from the next period on, and the ``FTC_*`` ones
wait for the ground. One behaviour test per parameter, parametrized over the table: a
parameter added without one fails :func:`test_every_parameter_has_a_behaviour_test`.

The ground-station flight limits act on the pilot (a fake guidance records what it was
told), the detector's on the running octo detector of a :class:`FlightCore` (the
isolator's and the ESC monitor's verdicts), FTC_TEL_TMO on the daemon in process (memory
transport, manual clock).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from mixers.airframe import load_airframe
from mixers.table import default_table
from ftc_service.control.core import FlightCore
from ftc_service.control.detectors.base import DetectorInput
from ftc_service.control.isolation import RPM_TO_RAD_S
from ftc_service.control.telemetry import AttitudeSample
from ftc_service.gcs.commands import Arm, Denied, GotoLocal, ReturnToLaunch, Takeoff, Velocity
from ftc_service.gcs.params import ParamError, float32, set_checked
from ftc_service.gcs.pilot import VehicleState
from ftc_service.gcs.server import ParamServer
from ftc_service.gcs.setup import daemon_params
from ftc_service.runtime.daemon import DaemonOptions
from test_gcs_units import make_pilot

pytestmark = pytest.mark.timeout(120)
AF = load_airframe("coax_octo_paper")
TABLE = default_table(AF)
DT = 0.005
W = np.full(8, AF.hover_speed_rad_s)
HEALTHY = [True] * 8
LEVEL = AttitudeSample(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class Rig:
    """A pilot (fake guidance) and a core's octo detector behind the daemon's table."""

    def __init__(self) -> None:
        self.core = FlightCore(AF, TABLE)
        self.daemon = SimpleNamespace(core=self.core, options=DaemonOptions())
        self.pilot, self.guidance, self.store = make_pilot()
        self.airborne = False
        self.table = daemon_params(self.daemon, {"s": self.pilot.settings}, self.pilot,
                                   airborne=lambda: self.airborne)

    def set(self, name: str, value: float) -> None:
        set_checked(self.table, name, value)

    def flying(self) -> None:
        """Armed, taken off, holding at 2.5 m."""
        p = self.pilot
        p.update(VehicleState(1.0, (0.0, 0.0, 0.0), False, False))
        p.command(Arm())
        p.command(Takeoff(None))
        self.guidance.target_reached = True
        p.update(VehicleState(5.0, (0.0, 0.0, -2.5), True, False))


SETTABLE = [p.name for p in Rig().table if p.set is not None]


# ------------------------------------------------------------------ behaviours
def _takeoff_altitude(rig: Rig) -> None:
    p = rig.pilot
    p.update(VehicleState(1.0, (0.0, 0.0, 0.0), False, False))
    p.command(Arm())
    rig.set("MIS_TAKEOFF_ALT", 4.0)
    p.command(Takeoff(None))
    assert rig.guidance.calls[-1] == ("takeoff", 4.0)


def _cruise(rig: Rig) -> None:
    rig.flying()
    rig.pilot.command(GotoLocal(10.0, 0.0, -3.0))
    assert rig.guidance.calls[-1][-1] == 3.0
    rig.set("MPC_XY_CRUISE", 1.5)
    rig.pilot.command(GotoLocal(20.0, 0.0, -3.0))
    assert rig.guidance.calls[-1] == ("goto", 20.0, 0.0, 3.0, 1.5)


def _max_speed(rig: Rig) -> None:
    rig.flying()
    rig.pilot.command(Velocity(4.0, 0.0, 0.0))
    rig.set("MPC_XY_VEL_MAX", 3.0)
    with pytest.raises(Denied, match="MPC_XY_VEL_MAX 3"):
        rig.pilot.command(Velocity(4.0, 0.0, 0.0))


def _geofence_radius(rig: Rig) -> None:
    rig.flying()
    rig.pilot.command(GotoLocal(80.0, 0.0, -3.0))
    rig.set("GF_MAX_HOR_DIST", 50.0)
    with pytest.raises(Denied, match="geofence 50 m"):
        rig.pilot.command(GotoLocal(80.0, 0.0, -3.0))


def _geofence_altitude(rig: Rig) -> None:
    rig.flying()
    rig.pilot.command(GotoLocal(0.0, 0.0, -40.0))
    rig.set("GF_MAX_VER_DIST", 30.0)
    with pytest.raises(Denied, match="GF_MAX_VER_DIST"):
        rig.pilot.command(GotoLocal(0.0, 0.0, -40.0))


def _rtl_altitude(rig: Rig) -> None:
    rig.flying()
    rig.set("RTL_RETURN_ALT", 8.0)
    rig.pilot.command(ReturnToLaunch())
    assert rig.guidance.calls[-1][:4] == ("goto", 0.0, 0.0, 8.0)   # climbs there first


def _detector_input(t: float, failed: tuple[int, ...] = ()) -> DetectorInput:
    """One period, level, 1 m up, motors on: the observer channel runs."""
    return DetectorInput(t, DT, LEVEL, None, 1.0, True, np.full(8, 0.5), np.zeros(4), W, 0.0, failed)


def _holdoff_end(rig: Rig, change_to: float | None) -> float:
    """When the observer channel's hold-off after a switch at 0.1 s ends, the hold-off
    set to ``change_to`` 0.05 s into it."""
    det = rig.core.detector
    det.step(_detector_input(0.0))
    det.hold_off(0.1)
    for k in range(1, 400):
        t = k * DT
        if change_to is not None and k == 30:
            rig.set("FTC_ISO_HOLDOFF", change_to)
        det.step(_detector_input(t))
        if t > 0.1 and not det.holding_off:
            return round(t - 0.1, 3)
    return math.inf


def _holdoff(rig: Rig) -> None:
    assert _holdoff_end(Rig(), None) == pytest.approx(0.5, abs=DT)
    assert _holdoff_end(rig, 0.2) == pytest.approx(0.2, abs=DT)      # the hold-off under way too


def _feed(rig: Rig, residuals: list[float], seconds: float = 1.0) -> list[tuple[float, str]]:
    """The running isolator's verdicts (time, kind) on constant residuals r1..r6."""
    iso = rig.core.detector.isolator
    iso.reset()
    out = []
    for k in range(round(seconds / DT)):
        v = iso.update(k * DT, DT, residuals, 0.0, HEALTHY, W)
        if v is not None:
            out.append((round(k * DT, 3), v.kind))
            if v.kind != "detected":
                break
    return out


def _isolation_timeout(rig: Rig) -> None:
    yaw_only = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]           # no arm matches: cleared after the timeout
    (t0, k0), (t1, k1) = _feed(rig, yaw_only)
    assert (k0, k1) == ("detected", "cleared") and t1 - t0 == pytest.approx(0.505)   # the first sample beyond
    rig.set("FTC_ISO_TMO", 0.1)
    (t0, _), (t1, _) = _feed(rig, yaw_only)
    assert t1 - t0 == pytest.approx(0.105)


def _rp_threshold(rig: Rig) -> None:
    roll = [0.0, 0.0, 0.0, 0.3, 0.0, 0.0]
    assert _feed(rig, roll)[0][1] == "detected"
    rig.set("FTC_ISO_RP_THR", 0.4)
    assert _feed(rig, roll) == [] and _feed(rig, [0.0, 0.0, 0.0, 0.0, 0.3, 0.0]) == []   # r4 and r5


def _yaw_threshold(rig: Rig) -> None:
    yaw = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    assert _feed(rig, yaw)[0][1] == "detected"
    rig.set("FTC_ISO_YAW_THR", 1.2)
    assert _feed(rig, yaw) == []


def _persistence(rig: Rig) -> None:
    roll = [0.0, 0.0, 0.0, 0.3, 0.0, 0.0]
    assert _feed(rig, roll)[0] == (0.005, "detected")     # the second sample
    rig.set("FTC_ISO_PERSIST", 10)
    assert _feed(rig, roll)[0] == (0.045, "detected")     # the tenth


def _esc_verdicts(rig: Rig, speed_fraction: float) -> list[int]:
    """The running ESC monitor: one sample at the modelled speed, then six with motor 3 at
    ``speed_fraction`` of it (not flat within the stuck check's eight); the sample numbers
    (1-based) with an ``off`` verdict on it."""
    esc = rig.core.detector.esc
    esc.reset()
    good = W / RPM_TO_RAD_S
    low = good.copy()
    low[2] *= speed_fraction
    return [k + 1 for k, rpm in enumerate([good] + [low] * 6) if esc.update_kinds(rpm, W, HEALTHY) == [(3, "off")]]


def _esc_tolerance(rig: Rig) -> None:
    assert _esc_verdicts(rig, 0.8)[:1] == [3]            # 20 % short: failed with 0.15, two samples
    rig.set("FTC_ESC_REL_TOL", 0.3)
    assert _esc_verdicts(rig, 0.8) == []


def _esc_samples(rig: Rig) -> None:
    assert _esc_verdicts(rig, 0.5)[:1] == [3]
    rig.set("FTC_ESC_SAMPLES", 5)
    assert _esc_verdicts(rig, 0.5)[:1] == [6]


def _telemetry_timeout(rig: Rig) -> None:
    """The daemon's watch: 0.3 s of silence is a loss with FTC_TEL_TMO 0.2, not with 0.5."""
    from test_daemon_loop import start

    async def silence(tmp_path, timeout_s: float | None) -> bool:
        daemon, task, vehicle, clock = await start(tmp_path)
        await vehicle.fly(20)
        if timeout_s is not None:
            set_checked(daemon.link.params.params, "FTC_TEL_TMO", timeout_s)
        await clock.advance(0.3)
        lost = daemon.telemetry_lost
        daemon.request_stop("test")
        await asyncio.wait_for(task, 5)
        return bool(lost)

    import tempfile
    with tempfile.TemporaryDirectory() as a, tempfile.TemporaryDirectory() as b:
        from pathlib import Path
        assert not asyncio.run(silence(Path(a), None))
        assert asyncio.run(silence(Path(b), 0.2))


BEHAVIOURS: dict[str, Callable[[Rig], None]] = {
    "MIS_TAKEOFF_ALT": _takeoff_altitude, "MPC_XY_CRUISE": _cruise, "MPC_XY_VEL_MAX": _max_speed,
    "GF_MAX_HOR_DIST": _geofence_radius, "GF_MAX_VER_DIST": _geofence_altitude, "RTL_RETURN_ALT": _rtl_altitude,
    "FTC_TEL_TMO": _telemetry_timeout, "FTC_ISO_HOLDOFF": _holdoff, "FTC_ISO_TMO": _isolation_timeout,
    "FTC_ISO_RP_THR": _rp_threshold, "FTC_ISO_YAW_THR": _yaw_threshold, "FTC_ISO_PERSIST": _persistence,
    "FTC_ESC_REL_TOL": _esc_tolerance, "FTC_ESC_SAMPLES": _esc_samples,
}


def test_every_parameter_has_a_behaviour_test():
    assert sorted(SETTABLE) == sorted(BEHAVIOURS)


@pytest.mark.parametrize("name", SETTABLE)
def test_a_value_in_range_changes_the_behaviour(name):
    BEHAVIOURS[name](Rig())


# ---------------------------------------------------------------------- ranges
@pytest.mark.parametrize("name", SETTABLE)
def test_out_of_range_is_refused_and_the_bounds_are_met_within_float32(name):
    rig = Rig()
    p = rig.table.at(rig.table.index(name))
    assert p is not None and p.low is not None and p.high is not None and p.low <= p.get() <= p.high
    before = p.get()
    span = max(1.0, p.high - p.low)
    for bad in (p.low - 0.01 * span, p.high + 0.01 * span, 1e30, -1e30, math.nan, math.inf):
        with pytest.raises(ParamError, match=r"range \["):
            rig.set(name, bad)
        assert p.get() == before
    for bound in (p.low, p.high):
        rig.set(name, float32(bound))       # as PARAM_SET carries it: 0.01 -> 0.0099999998
        assert p.get() == bound             # taken as the bound itself


def test_ftc_parameters_wait_for_the_ground_the_flight_limits_do_not():
    rig = Rig()
    rig.airborne = True
    for name in SETTABLE:
        p = rig.table.at(rig.table.index(name))
        assert p is not None
        value = p.low if p.get() != p.low else p.high
        if name.startswith("FTC_"):
            with pytest.raises(ParamError, match="not in flight"):
                rig.set(name, value)
        else:
            rig.set(name, value)
            assert p.get() == value


def test_a_refused_set_answers_the_old_value_and_names_the_range():
    rig = Rig()
    sent: list = []
    texts: list = []
    server = ParamServer(rig.table, sent.append, lambda text, severity: texts.append(text))
    for name, value in (("FTC_ISO_PERSIST", 1e30), ("FTC_ESC_SAMPLES", 1e30), ("FTC_TEL_TMO", 0.001)):
        server.handle(M.MAVLink_param_set_message(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32))
    assert [(m.param_id, m.param_value) for m in sent] == [("FTC_ISO_PERSIST", 2.0), ("FTC_ESC_SAMPLES", 2.0),
                                                          ("FTC_TEL_TMO", 0.5)]
    assert texts == ["FTC: FTC_ISO_PERSIST 1e+30 refused: range [1, 200]",
                     "FTC: FTC_ESC_SAMPLES 1e+30 refused: range [1, 200]",
                     "FTC: FTC_TEL_TMO 0.001 refused: range [0.01, 60]"]
    assert server.refused == 3
    # the documented minimum as float32 is taken
    server.handle(M.MAVLink_param_set_message(1, 1, b"FTC_TEL_TMO", 0.01, M.MAV_PARAM_TYPE_REAL32))
    assert rig.daemon.options.telemetry_timeout_s == 0.01 and server.refused == 3


def test_the_docs_give_every_parameter_s_range():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "daemon.md").read_text()
    rig = Rig()
    for p in rig.table:
        if p.set is None:
            continue
        row = next((line for line in doc.splitlines() if line.startswith(f"| {p.name} ")), None)
        assert row is not None, p.name
        assert f"{p.low:g} .. {p.high:g}" in row, (p.name, row)


def test_an_observer_on_a_vehicle_lying_on_its_side_restarts_instead_of_raising():
    # issue 21: FTC_ISO_PERSIST = 1e30 kept the observer from ever restarting; on the ground
    # after the impact, at a pitch near 90 degrees, its Euler model overflowed and
    # wrap_pi(inf) raised "math domain error" every period
    from ftc_service.control.model import RotationalModel
    from ftc_service.control.observer import SuperTwistingObserver

    obs = SuperTwistingObserver(RotationalModel(AF))
    obs.reset(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for k in range(3000):
        pitch = min(math.pi / 2 - 1e-4, 0.3 * k * DT)      # tipping over, then lying there
        res = obs.update(DT, 0.2, pitch, 0.1, 0.5, 0.3, 0.2, 0.0, 0.0, 0.0, 0.0)
        assert all(math.isfinite(r) for r in res)
    assert obs.diverged > 0


def test_a_core_whose_observer_never_restarts_survives_a_vehicle_tipping_over():
    # the flight of issue 21 in the core: detection off (persistence 1e30 as the settings
    # file still takes it; a parameter is refused beyond 200), the vehicle tips over to a
    # pitch near 90 degrees with the motors on. Before: the estimate went NaN for good (or
    # inf, and wrap_pi raised "math domain error" every period)
    from ftc_service.control.core import CoreConfig, FlightPlan
    from ftc_service.control.telemetry import PositionSample

    cfg = CoreConfig()
    cfg = cfg.model_copy(update={"isolation": cfg.isolation.model_copy(update={"persistence_samples": 10 ** 30})})
    core = FlightCore(AF, TABLE, cfg, FlightPlan(takeoff_s=0.0, altitude_m=1.0, land_s=600.0))
    for k in range(3000):
        t = k * DT
        pitch = min(math.pi / 2 - 1e-4, max(0.0, (t - 5.0) * 1.5))
        core.on_attitude(AttitudeSample(t, 0.0, pitch, 0.0, 0.0, 1.5 if 5.0 < t < 6.1 else 0.0, 0.0))
        core.on_position(PositionSample(t, np.array([0.0, 0.0, -min(1.0, 0.5 * t)]), np.zeros(3)))
        core.step(t)
        assert np.isfinite(core.detector.residuals).all(), t
    assert core.detector.observer.diverged > 0
