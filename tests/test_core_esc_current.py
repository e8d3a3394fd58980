"""The modelled motor current: from the SITL's rotor torque into ESC_STATUS, through the codec and
the daemon's input checks, to the core's ESC sample."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from mixers.airframe import load_airframe
from sitl.esc_status import motor_current_a, pack_esc_status
from sitl.plant import Plant, PlantConfig
from ftc_service.runtime import codec
from ftc_service.runtime.clock import VehicleClock
from ftc_service.runtime.inputs import MAX_MOTOR_CURRENT_A, DropReason, InputGate

AF = load_airframe("coax_octo_paper")
KQ = PlantConfig().motor_torque_constant_nm_a


def hovering(**cfg):
    plant = Plant(AF, PlantConfig(noise=False, **cfg), seed=1)
    plant.place([0.0, 0.0, -10.0], omega_rad_s=[AF.hover_speed_rad_s] * 8)
    plant.set_command(AF.thrust_coefficient * np.full(8, AF.hover_speed_rad_s) ** 2 / AF.max_thrust_n)
    return plant


def test_the_sitl_reports_the_modelled_current_zero_for_a_stopped_rotor():
    plant = hovering()
    for _ in range(20):
        plant.advance(0.005)
    w = plant.truth.omega_rad_s
    dw = plant.derivative()[13:21]
    expected = motor_current_a(w, dw, AF.rotor.kt_nm_s2, AF.rotor.inertia_kg_m2, KQ)
    np.testing.assert_allclose(plant.sense().current_a, expected, rtol=1e-9, atol=1e-12)
    # hover: drag torque kt w^2 over the torque constant, 2.3 A per motor
    assert expected == pytest.approx(AF.rotor.kt_nm_s2 * AF.hover_speed_rad_s ** 2 / KQ, rel=1e-3)
    plant.inject_fault(3, "off")
    for _ in range(100):
        plant.advance(0.005)
    cur = plant.sense().current_a
    assert cur[2] == 0.0 and cur[3] > 1.0            # a braked, stopped rotor draws nothing
    plant.inject_fault(5, "prop_loss")
    plant.advance(0.005)
    assert plant.sense().current_a[4] < 0.05          # no propeller: no drag torque


def test_the_plain_function_knows_braking_and_freewheeling():
    w = np.array([300.0, 300.0, 300.0])
    cur = motor_current_a(w, np.array([0.0, -1e6, 0.0]), 7e-7, 4e-5, 0.02, driven=np.array([True, True, False]))
    assert cur[0] == pytest.approx(7e-7 * 300.0 ** 2 / 0.02) and cur[1] == 0.0 and cur[2] == 0.0


def test_esc_status_current_reaches_the_core_sample():
    v = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    asm = codec.EscAssembler(8)
    sample = None
    for index, cur in ((0, [1.0, 2.0, 3.0, 4.0]), (4, [5.0, 6.0, 0.0, 0.5])):
        (msg,) = mavlink.MAVLink(None).parse_buffer(pack_esc_status(v, 1.0, index, [100] * 4, current=cur))
        status = codec.decode_esc_status(msg)
        assert status is not None and status.current_a == pytest.approx(tuple(cur))
        sample = asm.add(status)
    assert sample is not None
    np.testing.assert_allclose(sample.current_a, [1, 2, 3, 4, 5, 6, 0, 0.5])


@pytest.mark.parametrize("bad", [-0.1, MAX_MOTOR_CURRENT_A + 1.0, float("nan"), float("inf")])
def test_an_impossible_current_is_counted_and_dropped(bad):
    clock = VehicleClock(0.005)
    clock.offer(1.0, 0.0)
    gate = InputGate(AF, clock)
    assert gate.esc_half(1.0, 0, (100, 100, 100, 100), 0.0, (1.0, 1.0, 1.0, 1.0))
    assert not gate.esc_half(1.0, 4, (100, 100, 100, 100), 0.0, (1.0, bad, 1.0, 1.0))
    assert gate.drops[DropReason.CURRENT_RANGE.value] == 1
    assert gate.esc_half(1.0, 4, (100, 100, 100, 100), 0.0, (1.0, 0.0, 1.0, 1.0))
