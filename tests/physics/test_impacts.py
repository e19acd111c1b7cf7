"""Impacts with a coefficient of restitution, and the ball-seat control valve's area law."""

import math

import numpy as np
import pytest

from vinjector import InjectorParameters, simulate_shot
from vinjector.physics import model
from vinjector.physics.parameters import InjectorParameters as Params

RESTITUTION = ("armature_seat_restitution_coefficient", "armature_stop_restitution_coefficient",
               "needle_seat_restitution_coefficient", "needle_stop_restitution_coefficient")


def bouncing(e, **more):
    p = InjectorParameters.preset("passenger-car")
    return p.replace(**{name: e for name in RESTITUTION}, **more)


def reversals(lift):
    """How often a lift trace turns round (a rebound off a stop turns it; a body resting on
    its stop does not move at all)."""
    step = np.diff(lift)
    moving = step[np.abs(step) > 1e-12]
    return int(np.count_nonzero(np.sign(moving[1:]) != np.sign(moving[:-1])))


def test_paper_stops_are_inelastic_by_default():
    p = Params()
    assert all(getattr(p, name) == 0.0 for name in RESTITUTION)
    assert p.valve_curtain_flow_coefficient == 0.0
    assert all(getattr(InjectorParameters.preset("paper"), name) == 0.0 for name in RESTITUTION)


def test_armature_bounces_and_comes_to_rest():
    p = bouncing(0.6)
    r = simulate_shot(1e-3, 1000e5, p, sample_interval_s=0.2e-6)
    inelastic = simulate_shot(1e-3, 1000e5, bouncing(0.0), sample_interval_s=0.2e-6)
    x = r.trace.armature_lift_m
    assert reversals(x) >= reversals(inelastic.trace.armature_lift_m) + 2
    assert r.at_rest
    assert r.final_state.armature_mode == model.SEAT
    assert r.final_state.needle_mode == model.SEAT


def test_a_bounce_changes_the_quantity_both_solvers_alike():
    p = bouncing(0.5)
    et, rail = 400e-6, 1600e5
    fast = simulate_shot(et, rail, p)
    ref = simulate_shot(et, rail, p, solver="reference")
    assert fast.quantity_mg != pytest.approx(simulate_shot(et, rail, bouncing(0.0)).quantity_mg,
                                             rel=1e-3)
    assert fast.quantity_mg == pytest.approx(ref.quantity_mg, rel=1e-3)
    assert abs(fast.end_of_injection_s - ref.end_of_injection_s) <= 2e-6


@pytest.mark.parametrize("e", [0.3, 0.9, 0.95])
def test_lively_stops_do_not_chatter(e):
    """Even a nearly elastic stop ends in rest within a bounded number of steps: each
    rebound is e times slower, and below the rest speed the body sticks."""
    p = bouncing(e, impact_rest_velocity_m_per_s=1e-3)
    r = simulate_shot(1e-3, 1600e5, p)
    assert r.at_rest
    # measured: 363 steps at e = 0.3, 1,609 at 0.95 (231 with inelastic stops)
    assert r.steps < 5_000


def test_rest_speed_bounds_the_bounces():
    """A higher rest speed: fewer bounces, the same end state."""
    slow = simulate_shot(1e-3, 1000e5, bouncing(0.6, impact_rest_velocity_m_per_s=1e-3),
                         sample_interval_s=0.2e-6)
    quick = simulate_shot(1e-3, 1000e5, bouncing(0.6, impact_rest_velocity_m_per_s=1.0),
                          sample_interval_s=0.2e-6)
    assert reversals(quick.trace.armature_lift_m) < reversals(slow.trace.armature_lift_m)
    assert slow.at_rest and quick.at_rest


def test_curtain_area_law():
    p = InjectorParameters.preset("passenger-car")
    c = model.derive_constants(p, energizing_time_s=1e-3, rail_pressure_pa=1000e5,
                               supply_voltage_v=p.supply_voltage_v,
                               fuel_temperature_c=40.0, coil_temperature_c=20.0)
    orifice = p.outlet_flow_coefficient * math.pi / 4 * p.outlet_orifice_diameter_m ** 2
    curtain_per_lift = p.valve_curtain_flow_coefficient * math.pi * p.valve_seat_diameter_m
    small = 5e-6
    assert model.outlet_flow_area_m2(small, c) == pytest.approx(curtain_per_lift * small)
    assert model.outlet_flow_area_m2(p.armature_stroke_m, c) == pytest.approx(orifice)
    # the crossover lies inside the stroke: the orifice limits the open valve
    assert orifice / curtain_per_lift < p.armature_stroke_m


def test_paper_law_without_curtain():
    p = InjectorParameters.preset("paper")
    c = model.derive_constants(p, energizing_time_s=1e-3, rail_pressure_pa=500e5,
                               supply_voltage_v=15.0, fuel_temperature_c=40.0,
                               coil_temperature_c=20.0)
    orifice = p.outlet_flow_coefficient * math.pi / 4 * p.outlet_orifice_diameter_m ** 2
    half = p.armature_stroke_m / 2
    assert model.outlet_flow_area_m2(half, c) == orifice * half / p.armature_stroke_m
