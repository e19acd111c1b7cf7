"""The peak-and-hold drive against the RL circuit solved by hand, and what it changes.

With the winding shorted (fault ``coil_short``) the solenoid makes no force, the armature
stays seated and the circuit is a plain R-L: every phase of the drive has a closed form.
"""

import math

import numpy as np
import pytest

from vinjector import InjectorFault, default_parameters, simulate_shot
from vinjector.physics import model

PH = dict(drive_peak_current_a=19.0, drive_boost_voltage_v=65.0, drive_peak_time_s=0.4e-3,
          drive_hold_current_a=12.5, drive_clamp_voltage_v=65.0)
RAIL = 800e5
ET = 1.0e-3


def _rl(params):
    """R (shorted winding: the series part only) and tau of the circuit."""
    r = params.series_resistance_ohm
    return r, params.coil_inductance_h / r


def _expected_current(t, params):
    """The current of the peak-and-hold drive into a shorted coil, by hand."""
    r, tau = _rl(params)
    vb, ipk, tpk = params.drive_boost_voltage_v, params.drive_peak_current_a, params.drive_peak_time_s
    ih, vc = params.drive_hold_current_a, params.drive_clamp_voltage_v
    t_peak = -tau * math.log(1.0 - ipk * r / vb)                 # boost reaches the peak
    t_hold = tpk + tau * math.log((ipk + vc / r) / (ih + vc / r))  # clamp down to the hold
    t_zero = ET + tau * math.log((ih + vc / r) / (vc / r))       # quench to zero
    if t < t_peak:
        return vb / r * (1.0 - math.exp(-t / tau))
    if t < tpk:
        return ipk
    if t < t_hold:
        return (ipk + vc / r) * math.exp(-(t - tpk) / tau) - vc / r
    if t < ET:
        return ih
    if t < t_zero:
        return (ih + vc / r) * math.exp(-(t - ET) / tau) - vc / r
    return 0.0


@pytest.mark.parametrize("solver", ["fast", "reference"])
def test_peak_and_hold_current_follows_the_rl_circuit_phase_by_phase(solver):
    params = default_parameters().replace(**PH)
    shot = simulate_shot(ET, RAIL, params, solver=solver, sample_interval_s=2e-6,
                         fault=InjectorFault(coil_short=True), duration_s=1.3e-3)
    tr = shot.trace
    assert shot.quantity_mg == 0.0 and np.all(tr.armature_lift_m == 0.0)
    expected = np.array([_expected_current(t, params) for t in tr.time_s])
    np.testing.assert_allclose(tr.current_a, expected, atol=2e-3)
    r, _ = _rl(params)
    # What the driver applies: boost, the held current's R i, clamp, nothing once open.
    v = dict(zip(np.round(tr.time_s * 1e6).astype(int), tr.voltage_v))
    assert v[20] == pytest.approx(65.0)
    assert v[300] == pytest.approx(r * 19.0, rel=1e-9)
    assert v[700] == pytest.approx(r * 12.5, rel=1e-9)
    assert v[1010] == pytest.approx(-65.0)
    assert v[1200] == 0.0


def test_a_weak_boost_that_misses_the_peak_is_raised_to_the_hold_by_the_supply():
    params = default_parameters().replace(**dict(PH, drive_boost_voltage_v=8.0,
                                                  drive_peak_time_s=0.1e-3))
    shot = simulate_shot(ET, RAIL, params, sample_interval_s=2e-6,
                         fault=InjectorFault(coil_short=True), duration_s=0.9e-3)
    r, tau = _rl(params)
    i_pk = 8.0 / r * (1.0 - math.exp(-0.1e-3 / tau))        # where the boost got to
    assert i_pk < 12.5
    vs = params.supply_voltage_v / r
    t_hold = 0.1e-3 + tau * math.log((vs - i_pk) / (vs - 12.5))
    tr = shot.trace
    for t, i in zip(tr.time_s, tr.current_a):
        if 0.1e-3 < t < t_hold:
            assert i == pytest.approx(vs - (vs - i_pk) * math.exp(-(t - 0.1e-3) / tau), abs=2e-3)
        elif t_hold + 2e-6 < t < ET:
            assert i == 12.5


def test_peak_and_hold_opens_sooner_closes_sooner_and_injects_at_shorter_pulses():
    paper = default_parameters()
    ph = paper.replace(**PH)
    a, b = simulate_shot(ET, RAIL, paper), simulate_shot(ET, RAIL, ph)
    assert b.start_of_injection_s < a.start_of_injection_s
    assert b.end_of_injection_s - ET < a.end_of_injection_s - ET

    def minimum_pulse_s(params):
        for et_us in range(50, 1500, 10):
            if simulate_shot(et_us * 1e-6, RAIL, params).quantity_mg > 0.05:
                return et_us * 1e-6
        return math.inf

    assert minimum_pulse_s(ph) < 0.5 * minimum_pulse_s(paper)


@pytest.mark.parametrize("et_s, rail_pa", [(0.2e-3, 400e5), (0.5e-3, 1200e5), (1.5e-3, 1800e5),
                                           (3e-3, 800e5)])
def test_both_solvers_agree_on_peak_and_hold_shots(et_s, rail_pa):
    params = default_parameters().replace(**PH)
    fast = simulate_shot(et_s, rail_pa, params)
    ref = simulate_shot(et_s, rail_pa, params, solver="reference")
    assert fast.quantity_mg == pytest.approx(ref.quantity_mg, rel=1e-3, abs=1e-4)
    if ref.injected:
        assert fast.start_of_injection_s == pytest.approx(ref.start_of_injection_s, abs=2e-6)
        assert fast.end_of_injection_s == pytest.approx(ref.end_of_injection_s, abs=2e-6)


def test_an_open_coil_stays_dead_under_peak_and_hold():
    params = default_parameters().replace(**PH)
    shot = simulate_shot(ET, RAIL, params, fault=InjectorFault(coil_open=True),
                         sample_interval_s=10e-6)
    assert shot.quantity_mg == 0.0
    assert np.all(shot.trace.current_a == 0.0)
    assert shot.final_state.current_a == 0.0


def test_the_default_drive_is_the_papers_square_pulse():
    p = default_parameters()
    assert p.drive_peak_current_a == 0.0
    c = model.derive_constants(p, energizing_time_s=1e-3, rail_pressure_pa=RAIL,
                               supply_voltage_v=15.0, fuel_temperature_c=40.0,
                               coil_temperature_c=20.0)
    assert model.next_breakpoint_s(np.array([0, 0, 1, model.PULSE_ON]), c) == 1e-3


def test_the_compiled_cache_is_dropped_when_a_physics_source_changes(tmp_path, monkeypatch):
    """numba would keep an integrator compiled with an older model.py inlined."""
    from vinjector.physics import _jit

    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(_jit, "_PHYSICS", tmp_path)
    (tmp_path / "model.py").write_text("x = 1\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    (cache / "model.f-1.py311.nbi").write_text("old")
    _jit._drop_stale_cache()
    assert not (cache / "model.f-1.py311.nbi").exists()          # no stamp yet: dropped
    (cache / "model.f-1.py311.nbi").write_text("fresh")
    _jit._drop_stale_cache()
    assert (cache / "model.f-1.py311.nbi").exists()              # same sources: kept
    (tmp_path / "model.py").write_text("x = 2\n")
    _jit._drop_stale_cache()
    assert not (cache / "model.f-1.py311.nbi").exists()          # edited: dropped
