"""The physics against limits one can compute by hand."""

import math

import numpy as np
import pytest

from vinjector import InjectorFault, default_parameters, simulate_shot
from vinjector.physics import model
from vinjector.physics.parameters import InjectorParameters

P = default_parameters()
RAIL = 500e5


def test_current_before_lift_is_the_rl_step_response():
    # Armature seated: no motion, no back e.m.f.: i = V/R (1 - exp(-t R/L)).
    r = simulate_shot(5e-3, RAIL, sample_interval_s=1e-6)
    resistance = P.coil_resistance_20c_ohm * (1 + P.coil_temperature_coefficient_per_k
                                              * (P.coil_temperature_c - 20)) + P.series_resistance_ohm
    tau = P.coil_inductance_h / resistance
    tr = r.trace
    seated = (tr.armature_lift_m == 0.0) & (tr.time_s > 0) & (tr.time_s < 1e-3)
    assert seated.sum() > 20
    expected = P.supply_voltage_v / resistance * (1 - np.exp(-tr.time_s[seated] / tau))
    np.testing.assert_allclose(tr.current_a[seated], expected, rtol=1e-5)


def test_armature_lifts_when_magnet_beats_spring_and_pressure():
    # Lift-off current: Kf(0) i + (P_L - P_R) S_seat = preload + m1 g.
    r = simulate_shot(5e-3, RAIL, sample_interval_s=0.5e-6)
    tr = r.trace
    k = int(np.argmax(tr.armature_lift_m > 0))
    seat_area = math.pi / 4 * P.valve_seat_diameter_m ** 2
    i_lift = (P.armature_spring_preload_n + P.armature_mass_kg * 9.80665
              - (RAIL - P.return_pressure_pa) * seat_area) / P.force_constant_n_per_a
    assert tr.current_a[k - 1] <= i_lift <= tr.current_a[k] + 1e-9


def _density(p_pa, params=P):
    return params.density_c0_kg_per_m3 + params.density_c1_kg_per_m3_pa * p_pa \
        + params.density_c2_kg_per_m3_pa2 * p_pa ** 2


def test_open_valve_chamber_pressure_is_the_orifice_balance():
    # Valve fully open, needle on its stop: m_in = m_out through two orifices in series.
    a0 = P.inlet_flow_coefficient * math.pi / 4 * P.inlet_orifice_diameter_m ** 2
    a1 = P.outlet_flow_coefficient * math.pi / 4 * P.outlet_orifice_diameter_m ** 2
    pw = 40e5
    for _ in range(50):
        pw = (a0 ** 2 * _density(RAIL) * RAIL + a1 ** 2 * _density(pw) * P.return_pressure_pa) \
            / (a0 ** 2 * _density(RAIL) + a1 ** 2 * _density(pw))
    r = simulate_shot(8e-3, RAIL, sample_interval_s=10e-6)
    tr = r.trace
    plateau = (tr.time_s > 3e-3) & (tr.time_s < 7e-3)
    np.testing.assert_allclose(tr.chamber_pressure_pa[plateau], pw, rtol=2e-3)


def test_full_open_rate_is_the_nozzle_orifice_law():
    seat = P.nozzle_flow_coefficient * math.pi * P.needle_seat_diameter_m * math.sin(
        math.radians(P.needle_seat_half_angle_deg)) * P.needle_stroke_m
    holes = P.nozzle_flow_coefficient * P.nozzle_hole_count * math.pi / 4 * P.nozzle_hole_diameter_m ** 2
    area = seat * holes / math.hypot(seat, holes)
    rate = area * math.sqrt(2 * _density(RAIL) * (RAIL - P.nozzle_back_pressure_pa))
    r = simulate_shot(5e-3, RAIL)
    assert r.peak_rate_mg_per_ms == pytest.approx(rate * 1e3, rel=1e-9)


def test_needle_opens_at_the_force_balance_threshold():
    r = simulate_shot(5e-3, RAIL)
    at_open = simulate_shot(5e-3, RAIL, duration_s=r.start_of_injection_s).final_state
    ap = math.pi / 4 * P.control_piston_diameter_m ** 2
    ag = math.pi / 4 * P.needle_guide_diameter_m ** 2
    aseat = math.pi / 4 * P.needle_seat_diameter_m ** 2
    threshold = (RAIL * (ag - aseat) + P.nozzle_back_pressure_pa * aseat
                 - P.needle_spring_preload_n - P.needle_mass_kg * 9.80665) / ap
    # to the fast solver's tolerance (rtol 1e-5) on the located event
    assert at_open.chamber_pressure_pa == pytest.approx(threshold, rel=2e-5)


def test_no_pulse_no_injection_and_nothing_moves():
    r = simulate_shot(0.0, RAIL, sample_interval_s=10e-6, duration_s=2e-3)
    assert r.quantity_mg == 0.0 and not r.injected
    assert np.all(r.trace.chamber_pressure_pa == RAIL)
    assert np.all(r.trace.needle_lift_m == 0.0) and np.all(r.trace.current_a == 0.0)


@pytest.mark.parametrize("rail_bar", [200, 500, 1000, 2000])
def test_quantity_rises_with_energizing_time(rail_bar):
    q = [simulate_shot(et, rail_bar * 1e5).quantity_mg for et in np.arange(0.2e-3, 10e-3, 0.4e-3)]
    assert np.all(np.diff(q) >= 0)
    assert q[-1] > 100


@pytest.mark.parametrize("et_ms", [1, 3, 6])
def test_quantity_rises_with_rail_pressure(et_ms):
    q = [simulate_shot(et_ms * 1e-3, rail * 1e5).quantity_mg for rail in range(200, 2001, 200)]
    assert np.all(np.diff(q) > 0)


def test_minimum_energizing_time():
    # Below some energizing time the needle never opens: exactly zero, not a small number.
    short = [simulate_shot(et, RAIL) for et in (0.1e-3, 0.2e-3, 0.4e-3)]
    assert all(r.quantity_mg == 0.0 and not r.injected for r in short)
    assert simulate_shot(1e-3, RAIL).quantity_mg > 1.0


@pytest.mark.parametrize("et_ms,rail_bar", [(1, 500), (5, 500), (3, 1600)])
def test_integral_of_nozzle_flow_is_the_quantity(et_ms, rail_bar):
    r = simulate_shot(et_ms * 1e-3, rail_bar * 1e5, sample_interval_s=0.5e-6)
    tr = r.trace
    integral_mg = np.trapezoid(tr.injection_rate_kg_per_s, tr.time_s) * 1e6
    assert integral_mg == pytest.approx(r.quantity_mg, rel=2e-3)
    assert tr.quantity_kg[-1] * 1e6 == pytest.approx(r.quantity_mg, rel=1e-9)


@pytest.mark.parametrize("solver,overshoot", [("reference", 0.0), ("fast", 3e-5)])
@pytest.mark.parametrize("rail_bar", [200, 500, 2000])
def test_chamber_pressure_between_vapour_and_rail_pressure(rail_bar, solver, overshoot):
    vapour_pa = 1e3
    r = simulate_shot(5e-3, rail_bar * 1e5, solver=solver, sample_interval_s=1e-6)
    pw = r.trace.chamber_pressure_pa
    assert pw.min() > vapour_pa
    # The refilling chamber approaches rail pressure from below. The reference solver never
    # passes it; the fast one may, by about its relative tolerance (1e-5), no more.
    assert pw.max() <= rail_bar * 1e5 * (1 + overshoot)


def test_same_inputs_same_outputs_bit_for_bit():
    a = simulate_shot(3e-3, 800e5, sample_interval_s=5e-6)
    b = simulate_shot(3e-3, 800e5, sample_interval_s=5e-6)
    assert a.to_dict() == b.to_dict()
    assert np.array_equal(a.trace.needle_lift_m, b.trace.needle_lift_m)


def test_inputs_reproduce_the_result():
    a = simulate_shot(2e-3, 900e5, fuel_temperature_c=60, supply_voltage_v=14)
    b = simulate_shot(**a.inputs)
    assert b.to_dict() == a.to_dict()


def test_hotter_coil_opens_later_and_delivers_less():
    cold = simulate_shot(5e-3, RAIL)
    hot = simulate_shot(5e-3, RAIL, P.replace(coil_temperature_c=120.0))
    assert hot.hydraulic_delay_s > cold.hydraulic_delay_s
    assert hot.quantity_mg < cold.quantity_mg


def test_lower_supply_voltage_opens_later():
    assert simulate_shot(2e-3, RAIL, supply_voltage_v=12).hydraulic_delay_s > \
        simulate_shot(2e-3, RAIL, supply_voltage_v=15).hydraulic_delay_s


def test_warmer_fuel_is_lighter():
    assert simulate_shot(3e-3, RAIL, fuel_temperature_c=80).quantity_mg < \
        simulate_shot(3e-3, RAIL, fuel_temperature_c=20).quantity_mg


class TestFaults:
    def test_coil_open_and_short_and_stuck_closed_inject_nothing(self):
        for fault in (InjectorFault(coil_open=True), InjectorFault(coil_short=True),
                      InjectorFault(needle_stuck="closed")):
            r = simulate_shot(5e-3, RAIL, fault=fault)
            assert r.quantity_mg == 0.0 and not r.injected, fault

    def test_coil_short_draws_more_current(self):
        normal = simulate_shot(5e-3, RAIL, sample_interval_s=10e-6)
        short = simulate_shot(5e-3, RAIL, fault=InjectorFault(coil_short=True),
                              sample_interval_s=10e-6)
        assert short.trace.current_a.max() > normal.trace.current_a.max()

    def test_stuck_open_flows_for_the_whole_window(self):
        r = simulate_shot(1e-3, RAIL, fault=InjectorFault(needle_stuck="open"), duration_s=10e-3)
        full = simulate_shot(5e-3, RAIL).peak_rate_mg_per_ms
        assert r.quantity_mg == pytest.approx(full * 10.0, rel=1e-6)
        assert not r.at_rest

    def test_coking_cuts_the_flow(self):
        clean = simulate_shot(5e-3, RAIL)
        coked = simulate_shot(5e-3, RAIL, fault=InjectorFault(nozzle_flow_loss_pct=20))
        assert coked.peak_rate_mg_per_ms < 0.85 * clean.peak_rate_mg_per_ms

    def test_fault_values_are_checked(self):
        with pytest.raises(ValueError, match="nozzle_flow_loss_pct"):
            InjectorFault(nozzle_flow_loss_pct=120)
        with pytest.raises(ValueError, match="needle_stuck"):
            InjectorFault(needle_stuck="half")


def test_model_block_functions_match_their_equations():
    from vinjector.physics import chamber, fuel, solenoid

    # eq. 4 polynomial at full lift: Kf0 (1 + c1 + c2 + c3 + c4)
    kf = solenoid.force_constant_n_per_a(P.armature_stroke_m, P.armature_stroke_m,
                                         P.force_constant_n_per_a, P.force_map_c1,
                                         P.force_map_c2, P.force_map_c3, P.force_map_c4)
    assert kf == pytest.approx(P.force_constant_n_per_a * (1 + P.force_map_c1 + P.force_map_c2
                                                           + P.force_map_c3 + P.force_map_c4))
    # orifice law far above the transition: K S sqrt(2 rho dp)
    m = chamber.orifice_mass_flow_kg_per_s(1e-7, 830.0, 400e5, 1e5)
    assert m == pytest.approx(1e-7 * math.sqrt(2 * 830 * 400e5), rel=2e-6)
    assert chamber.orifice_mass_flow_kg_per_s(1e-7, 830.0, -400e5, 1e5) == pytest.approx(-m)
    # diesel at 100 MPa: the table's 850 kg/m^3 within the fit's error
    assert fuel.density_kg_per_m3(100e6, P.density_c0_kg_per_m3, P.density_c1_kg_per_m3_pa,
                                  P.density_c2_kg_per_m3_pa2, 1.0) == pytest.approx(850, abs=0.3)
    assert fuel.bulk_modulus_pa(0.0, P.bulk_modulus_c0_pa, P.bulk_modulus_c1,
                                P.bulk_modulus_c2_per_pa) == 1572e6
