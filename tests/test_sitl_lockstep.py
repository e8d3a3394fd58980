"""Plant.lockstep: the same floats, noise draws, truth records and state rows as its four calls."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mixers.airframe import load_airframe
from sitl.plant import Plant, PlantConfig
from sitl.truth import StateCsvWriter

AF = load_airframe("coax_octo_paper")
HOVER = 1.0 / AF.rotor.max_thrust_ratio    # the normalised command of a hover


def _take_off_hover_and_land(k: int, t_s: float) -> np.ndarray:
    """Climb, hover with a wobble, then descend (a touchdown under a parachute, else an impact)."""
    if t_s < 1.5:
        return np.full(8, 1.15 * HOVER)
    if t_s < 3.0:
        return HOVER + 0.02 * np.sin(np.arange(8) + 7.0 * t_s)
    return np.full(8, 0.97 * HOVER)


def _flip(k: int, t_s: float) -> np.ndarray:
    """Climb, then an uneven command that rolls the vehicle over: a tilt crash."""
    if t_s < 1.0:
        return np.full(8, 1.2 * HOVER)
    return np.array([0.5, 0.5, 0.6, 0.6, 0.5, 0.5, 0.4, 0.4])


def _odd_inputs(k: int, t_s: float) -> list[float]:
    """NaN, out-of-range values and a list instead of an array (clipped as set_command clips them)."""
    c = [1.1 * HOVER] * 8
    c[k % 8] = math.nan if k % 3 == 0 else (-0.5 if k % 3 == 1 else 1.7)
    return c


def _fly(config: PlantConfig, program, steps: int, use_lockstep: bool, period_s: float = 0.005,
         release_at: int | None = None, faults: bool = True):
    plant = Plant(AF, config, seed=7)
    records: list[dict] = []
    plant.add_listener(records.append)
    if faults:
        plant.schedule_fault(0.8, 3, "partial", 0.98)
        plant.schedule_fault(1.2525, 5, "partial", 0.99)
        plant.schedule_fault(2.0, 3, "ok")
        plant.schedule_fault(2.5, 1, "stuck")
        plant.schedule_fault(6.5, 2, "off")
    state = StateCsvWriter(None)
    state.sample(plant)
    frames = [plant.sense()]
    for k in range(steps):
        controls = program(k, plant.t_s)
        if k == release_at or not use_lockstep:
            plant.set_command(controls)
            if k == release_at:
                plant.release_parachute(source="test")
            plant.advance(period_s)
            state.sample(plant)
            frames.append(plant.sense())
        else:
            frames.append(plant.lockstep(controls, period_s, state))
        if plant.crashed:
            break
    return plant, records, state.columns._rows, frames


def _same_frame(a, b) -> bool:
    for fa, fb in zip(dataclasses.astuple(a), dataclasses.astuple(b)):
        if not np.array_equal(np.asarray(fa), np.asarray(fb), equal_nan=True):
            return False
        if np.asarray(fa).tobytes() != np.asarray(fb).tobytes():     # -0.0 and NaN bits too
            return False
    return True


def _assert_same(config, program, steps, **kw):
    pa, ra, rows_a, frames_a = _fly(config, program, steps, False, **kw)
    pb, rb, rows_b, frames_b = _fly(config, program, steps, True, **kw)
    assert ra == rb
    assert pa.t_s == pb.t_s and pa.crashed == pb.crashed and pa.on_ground == pb.on_ground
    assert pa.state_vector().tobytes() == pb.state_vector().tobytes()
    assert np.array(rows_a).tobytes() == np.array(rows_b).tobytes()
    assert len(frames_a) == len(frames_b)
    assert all(_same_frame(a, b) for a, b in zip(frames_a, frames_b))
    assert pa.command.tobytes() == pb.command.tobytes()
    return ra


@pytest.mark.parametrize("gusts", [False, True])
def test_lockstep_equals_its_four_calls_through_take_off_faults_and_touchdown(gusts):
    records = _assert_same(PlantConfig(gusts=gusts), _take_off_hover_and_land, 1400)
    kinds = [r["kind"] for r in records]
    assert "takeoff" in kinds and "fault_injected" in kinds and "fault_cleared" in kinds
    assert records[-1]["kind"] == "crash" and records[-1]["reason"] == "impact"


def test_lockstep_equals_its_four_calls_up_to_a_tilt_crash():
    records = _assert_same(PlantConfig(), _flip, 1000, faults=False)
    assert records[-1]["kind"] == "crash" and records[-1]["reason"] == "tilt"


def test_lockstep_equals_its_four_calls_under_a_parachute():
    records = _assert_same(PlantConfig(parachute=True, parachute_min_altitude_m=0.5), _take_off_hover_and_land,
                           1400, release_at=320)
    kinds = [r["kind"] for r in records]
    assert "parachute_deployed" in kinds and "touchdown" in kinds


@pytest.mark.parametrize("period_s", [0.005, 0.0025, 0.004])
def test_lockstep_equals_its_four_calls_on_odd_inputs_periods_and_without_noise(period_s):
    _assert_same(PlantConfig(noise=False), _odd_inputs, 300, period_s=period_s)
    _assert_same(PlantConfig(integration_step_s=0.0015), _take_off_hover_and_land, 300, period_s=period_s)


def test_lockstep_frame_is_a_sensor_frame_of_arrays():
    plant = Plant(AF, PlantConfig(), seed=1)
    plant.sense()
    frame = plant.lockstep(np.full(8, HOVER), 0.005)
    assert frame is plant.sense()
    assert isinstance(frame.pos_ned_m, np.ndarray) and frame.rpm.shape == (8,)
    with pytest.raises(dataclasses.FrozenInstanceError):
        frame.t_s = 0.0   # type: ignore[misc]
