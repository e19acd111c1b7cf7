"""The fast solver against the reference solver, and the solver contract."""

import numpy as np
import pytest

from vinjector import simulate_shot

# Energizing times 0.1-10 ms x rail pressures 200-2000 bar (issue 2).
GRID_ET_S = [0.1e-3, 0.7e-3, 1.5e-3, 3e-3, 6e-3, 10e-3]
GRID_RAIL_PA = [200e5, 700e5, 1300e5, 2000e5]
QUANTITY_REL = 1e-3          # 0.1 %
TIMING_ABS_S = 2e-6          # 2 us


@pytest.mark.parametrize("rail", GRID_RAIL_PA, ids=lambda p: f"{p / 1e5:.0f}bar")
@pytest.mark.parametrize("et", GRID_ET_S, ids=lambda t: f"{t * 1e3:g}ms")
def test_fast_agrees_with_reference(et, rail):
    ref = simulate_shot(et, rail, solver="reference")
    fast = simulate_shot(et, rail, solver="fast")
    assert fast.injected == ref.injected
    if ref.quantity_mg == 0.0:
        assert fast.quantity_mg == 0.0
        return
    assert fast.quantity_mg == pytest.approx(ref.quantity_mg, rel=QUANTITY_REL)
    assert abs(fast.start_of_injection_s - ref.start_of_injection_s) <= TIMING_ABS_S
    assert abs(fast.end_of_injection_s - ref.end_of_injection_s) <= TIMING_ABS_S


def test_grid_covers_no_injection_and_injection():
    q = [simulate_shot(et, 500e5).quantity_mg for et in GRID_ET_S]
    assert q[0] == 0.0 and q[-1] > 200


def test_traces_agree():
    ref = simulate_shot(4e-3, 900e5, solver="reference", sample_interval_s=10e-6)
    fast = simulate_shot(4e-3, 900e5, solver="fast", sample_interval_s=10e-6)
    n = min(len(ref.trace), len(fast.trace))
    np.testing.assert_allclose(fast.trace.quantity_kg[:n], ref.trace.quantity_kg[:n],
                               atol=ref.quantity_mg * 1e-9 * 1e-3 * 1e3)
    np.testing.assert_allclose(fast.trace.current_a[:n], ref.trace.current_a[:n], atol=1e-3)


def test_duration_gives_the_state_at_that_time():
    whole = simulate_shot(2e-3, 500e5, sample_interval_s=1e-6)
    part = simulate_shot(2e-3, 500e5, duration_s=1.5e-3)
    k = 1500
    assert part.final_state.needle_lift_m == pytest.approx(whole.trace.needle_lift_m[k], abs=1e-9)
    assert part.final_state.chamber_pressure_pa == pytest.approx(
        whole.trace.chamber_pressure_pa[k], rel=1e-5)
    assert part.quantity_mg == pytest.approx(whole.trace.quantity_kg[k] * 1e6, rel=1e-5)


def test_trace_runs_until_rest_without_duration():
    r = simulate_shot(1e-3, 500e5, sample_interval_s=10e-6)
    assert r.at_rest
    assert r.trace.time_s[-1] >= r.end_time_s
    assert r.trace.time_s[-1] < r.end_time_s + 20e-6


# The modern presets, on a grid through their ballistic region (the needle never reaching
# its stop) into full lift. Sub-0.1 mg trickles at the very onset of injection, where the
# quantity rises by 0.1 mg per microsecond of energizing, are held to 1 ug instead.
PRESET_GRID = {
    "passenger-car": ([400e5, 1000e5, 1600e5, 2000e5], [205e-6, 230e-6, 300e-6, 700e-6,
                                                       1.5e-3]),
    "heavy-duty": ([400e5, 1000e5, 1600e5, 2000e5], [215e-6, 240e-6, 300e-6, 700e-6,
                                                    1.5e-3]),
}
QUANTITY_FLOOR_MG = 1e-3


def _preset_cases():
    for name, (rails, ets) in PRESET_GRID.items():
        for rail in rails:
            for et in ets:
                yield pytest.param(name, et, rail,
                                   id=f"{name}-{et * 1e6:.0f}us-{rail / 1e5:.0f}bar")


@pytest.mark.parametrize("name, et, rail", list(_preset_cases()))
def test_presets_fast_agrees_with_reference(name, et, rail):
    from vinjector import InjectorParameters

    p = InjectorParameters.preset(name)
    ref = simulate_shot(et, rail, p, solver="reference")
    fast = simulate_shot(et, rail, p, solver="fast")
    assert fast.injected == ref.injected
    if not ref.injected:
        return
    assert abs(fast.quantity_mg - ref.quantity_mg) <= max(QUANTITY_REL * ref.quantity_mg,
                                                          QUANTITY_FLOOR_MG)
    assert abs(fast.start_of_injection_s - ref.start_of_injection_s) <= TIMING_ABS_S
    assert abs(fast.end_of_injection_s - ref.end_of_injection_s) <= TIMING_ABS_S


@pytest.mark.parametrize("name", list(PRESET_GRID))
def test_preset_grid_covers_the_ballistic_region(name):
    """Shots on the grid that inject without the needle ever reaching its stop, and shots
    that reach it."""
    from vinjector import InjectorParameters

    p = InjectorParameters.preset(name)
    rails, ets = PRESET_GRID[name]
    ballistic = full = 0
    for rail in rails:
        for et in ets:
            r = simulate_shot(et, rail, p, sample_interval_s=1e-6)
            lift = r.trace.needle_lift_m.max()
            ballistic += r.injected and lift < 0.99 * p.needle_stroke_m
            full += lift >= 0.99 * p.needle_stroke_m
    assert ballistic >= 6 and full >= 4, (ballistic, full)


def test_fast_solvers_tableau_is_scipys_rk45():
    """The fast solver writes Dormand-Prince 5(4) out (no scipy.integrate import at
    start-up); it must be scipy's RK45 to the last bit."""
    from scipy.integrate._ivp.rk import RK45

    from vinjector.physics.solvers import fast

    for name in ("A", "B", "C", "E", "P"):
        ours, scipys = getattr(fast, f"_{name}"), np.asarray(getattr(RK45, name), dtype=float)
        assert ours.shape == scipys.shape and np.array_equal(ours, scipys), name
        assert ours.flags.c_contiguous
