"""An injector with a memory: pulses that overlap the previous one continue from its state."""

import numpy as np
import pytest

from vinjector import Injector, simulate_shot
from vinjector.physics.result import InjectorState


def test_well_separated_pulses_equal_single_shots():
    inj = Injector()
    first = inj.fire(0.0, 1e-3, 500e5)
    second = inj.fire(0.050, 3e-3, 500e5)
    assert first.quantity_mg == simulate_shot(1e-3, 500e5).quantity_mg
    assert second.quantity_mg == pytest.approx(simulate_shot(3e-3, 500e5).quantity_mg, rel=1e-12)


def test_main_after_a_close_pilot_is_not_a_fresh_shot():
    # Pilot 0.8 ms, main 1.6 ms after the pilot's start: the needle of the pilot is still
    # moving, so the main opens sooner than from rest.
    inj = Injector()
    pilot = inj.fire(0.0, 0.8e-3, 800e5)
    assert pilot.injected and pilot.end_time_s > 1.6e-3
    main = inj.fire(1.6e-3, 2e-3, 800e5)
    alone = simulate_shot(2e-3, 800e5)
    assert main.inputs["initial_state"] is not None
    assert main.hydraulic_delay_s < alone.hydraulic_delay_s
    assert main.quantity_mg != pytest.approx(alone.quantity_mg, rel=1e-3)


def test_continuation_is_deterministic_and_reproducible_from_inputs():
    a, b = Injector(), Injector()
    for inj in (a, b):
        inj.fire(0.0, 0.8e-3, 800e5)
    ma = a.fire(1.2e-3, 2e-3, 800e5)
    mb = b.fire(1.2e-3, 2e-3, 800e5)
    assert ma.to_dict() == mb.to_dict()
    assert simulate_shot(**ma.inputs).to_dict() == ma.to_dict()


def test_pulses_out_of_order_are_refused():
    inj = Injector()
    inj.fire(1.0, 1e-3, 500e5)
    with pytest.raises(ValueError, match="before the previous pulse's start"):
        inj.fire(0.5, 1e-3, 500e5)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(pulses=st.lists(st.tuples(st.floats(0.0, 3e-3), st.floats(0.0, 4e-3)), min_size=2,
                       max_size=4),
       rail=st.floats(200e5, 2000e5))
def test_any_pulse_train_continues_physically(pulses, rail):
    """Pilot/main/post trains with any dwell (even starting while the previous pulse is
    still energized): every pulse gives a finite, non-negative quantity and the injector
    comes to rest after the last."""
    inj = Injector()
    t = 0.0
    for et, dwell in pulses:
        r = inj.fire(t, et, rail)
        assert r.quantity_mg >= 0.0 and r.quantity_mg < 1000.0
        t += dwell
    assert r.at_rest


def test_a_pulse_long_after_a_shot_that_never_came_to_rest():
    from vinjector import InjectorFault

    inj = Injector()
    stuck = InjectorFault(needle_stuck="open")
    first = inj.fire(0.0, 1e-3, 500e5, fault=stuck)
    assert not first.at_rest
    later = inj.fire(5.0, 1e-3, 500e5, fault=stuck)     # 5 s later: no error, same flow
    assert later.quantity_mg == pytest.approx(first.quantity_mg, rel=1e-3)
    healed = inj.fire(10.0, 1e-3, 500e5)
    assert healed.quantity_mg >= 0.0


def _rerun_state(inj, dt):
    """The state dt after the last pulse's start by re-running that whole shot."""
    last = inj._last
    inputs = dict(last.inputs, duration_s=dt, sample_interval_s=None)
    return simulate_shot(params=inj.params, **inputs).final_state


@pytest.mark.parametrize("first_et_s, gap_s, second_et_s, rail_pa", [
    (0.8e-3, 1.6e-3, 2e-3, 800e5),     # main while the pilot's needle still closes
    (0.5e-3, 0.9e-3, 1e-3, 1500e5),
    (2e-3, 2.2e-3, 0.3e-3, 1800e5),    # post right after a long main
    (0.3e-3, 0.45e-3, 0.8e-3, 1000e5),  # during the first pulse's current decay
])
def test_continuing_from_restart_points_equals_rerunning_the_previous_shot(
        first_et_s, gap_s, second_et_s, rail_pa):
    inj = Injector()
    first = inj.fire(0.0, first_et_s, rail_pa)
    assert first.restart_points is not None and len(first.restart_points) > 2
    assert gap_s < first.end_time_s                       # really a continuation
    rerun = simulate_shot(second_et_s, rail_pa, initial_state=_rerun_state(inj, gap_s))
    second = inj.fire(gap_s, second_et_s, rail_pa)
    assert second.quantity_mg == pytest.approx(rerun.quantity_mg, rel=1e-6)
    assert second.start_of_injection_s == pytest.approx(rerun.start_of_injection_s, abs=1e-8)
    assert second.end_of_injection_s == pytest.approx(rerun.end_of_injection_s, abs=1e-8)


def test_a_shot_continued_from_any_restart_point_reaches_the_same_state():
    """Mid-flight (needle open, armature moving back): a continuation from each restart
    point before that time lands on the state the uninterrupted shot has there."""
    et, rail = 1e-3, 900e5
    shot = simulate_shot(et, rail, restart_points=True)
    points = shot.restart_points
    times = points[:, 0]
    assert times[0] == 0.0 and (times[1:] > times[:-1]).all()
    assert times[-1] <= shot.end_time_s
    probe = 0.5 * (shot.start_of_injection_s + shot.end_of_injection_s) + 0.3e-3
    there = simulate_shot(et, rail, duration_s=probe).final_state
    assert there.needle_lift_m > 1e-6                     # a moving injector, not a rest
    n = 0
    for k in np.flatnonzero(times < probe)[::5]:
        row = points[k]
        state = InjectorState.from_arrays(row[1:8], row[8:].astype(np.int64))
        pulse = max(et - row[0], 0.0) if row[8 + 3] == 1 else 0.0
        cont = simulate_shot(pulse, rail, initial_state=state, duration_s=probe - row[0])
        got = cont.final_state
        assert got.needle_lift_m == pytest.approx(there.needle_lift_m, rel=1e-4)
        assert got.armature_lift_m == pytest.approx(there.armature_lift_m, rel=1e-4,
                                                    abs=1e-9)
        assert got.chamber_pressure_pa == pytest.approx(there.chamber_pressure_pa, rel=1e-4)
        assert got.current_a == pytest.approx(there.current_a, rel=1e-4, abs=1e-4)
        n += 1
    assert n >= 5


def test_the_reference_solver_keeps_no_restart_points_and_reruns():
    inj = Injector(solver="reference")
    first = inj.fire(0.0, 0.8e-3, 800e5)
    assert first.restart_points is None
    assert inj.state_at(1.2e-3, 800e5) == _rerun_state(inj, 1.2e-3)


@pytest.mark.parametrize("name", ["passenger-car", "heavy-duty"])
@pytest.mark.parametrize("first_et_s, gap_s, second_et_s, rail_pa", [
    (0.3e-3, 0.6e-3, 1e-3, 1600e5),     # pilot, then a main while its needle closes
    (0.25e-3, 0.4e-3, 0.8e-3, 800e5),   # during the pilot's current quench
    (1.0e-3, 0.5e-3, 0.3e-3, 1200e5),   # inside the first pulse's hold phase
    (0.5e-3, 0.2e-3, 0.3e-3, 1200e5),   # inside the first pulse's peak phase
])
def test_peak_and_hold_continues_from_restart_points(name, first_et_s, gap_s, second_et_s,
                                                     rail_pa):
    """A peak-and-hold pulse continued from a restart point inside the previous pulse goes
    on in the drive phase it was in, on the pulse's clock: the same as re-running it."""
    from vinjector import InjectorParameters

    inj = Injector(InjectorParameters.preset(name))
    inj.fire(0.0, first_et_s, rail_pa)
    rerun_state = _rerun_state(inj, gap_s)
    continued = inj.state_at(gap_s, rail_pa)
    assert continued.current_a == pytest.approx(rerun_state.current_a, rel=1e-5, abs=1e-5)
    assert continued.chamber_pressure_pa == pytest.approx(rerun_state.chamber_pressure_pa,
                                                          rel=1e-5)
    assert continued.armature_lift_m == pytest.approx(rerun_state.armature_lift_m, rel=1e-4,
                                                      abs=1e-10)
    assert continued.needle_lift_m == pytest.approx(rerun_state.needle_lift_m, rel=1e-4,
                                                    abs=1e-10)
    rerun = simulate_shot(second_et_s, rail_pa, inj.params, initial_state=rerun_state)
    second = inj.fire(gap_s, second_et_s, rail_pa)
    assert second.quantity_mg == pytest.approx(rerun.quantity_mg, rel=1e-4, abs=1e-4)


def test_a_main_that_starts_while_the_pilot_still_injects_reports_its_injection():
    # The needle is still open when the main starts: injection is under way from the main's
    # start (hydraulic delay 0), and it ends when the needle closes after the main.
    from vinjector import Injector, InjectorParameters

    for solver in ("fast", "reference"):
        injector = Injector(InjectorParameters.preset("passenger-car"), solver=solver)
        pilot = injector.fire(0.0, 230e-6, 1600e5)
        assert pilot.end_of_injection_s > 280e-6          # still injecting at the main's start
        main = injector.fire(280e-6, 1e-3, 1600e5)
        assert main.injected and main.quantity_mg > 20
        assert main.start_of_injection_s == 0.0 and main.hydraulic_delay_s == 0.0
        assert main.end_of_injection_s > 1e-3


@pytest.mark.parametrize("solver", ["fast", "reference"])
def test_past_rest_the_coil_current_decays_once_from_its_value_at_rest(solver):
    """The paper's drive switches the coil off without a quench: the current decays as
    exp(-t R / L) (tau 0.25 ms) and is still ~0.8 A where the injector comes to rest. A
    pulse soon after starts from that current, the same as re-running the first shot up to
    it; long after, from rest (None). Decaying the window-end state from the time of rest
    (the old closed form) counted the decay in between twice and gave None throughout."""
    inj = Injector(solver=solver)
    first = inj.fire(0.0, 1e-3, 500e5)
    assert first.at_rest
    t_rest = first.end_time_s
    for dt in (t_rest + 1e-5, t_rest + 2e-4, t_rest + 1e-3, 5e-3, 30e-3):
        rerun = _rerun_state(inj, dt)
        got = inj.state_at(dt, 500e5)
        if abs(rerun.current_a) < 1e-6:
            assert got is None, dt
            continue
        assert got is not None, dt
        assert got.current_a == pytest.approx(rerun.current_a, rel=1e-9), dt
        assert got.armature_lift_m == pytest.approx(rerun.armature_lift_m, abs=1e-15)
        assert got.needle_lift_m == pytest.approx(rerun.needle_lift_m, abs=1e-15)
    # by hand: tau = L / R, from the current at rest
    p = inj.params
    tau_s = p.coil_inductance_h / (p.coil_resistance_20c_ohm * (
        1.0 + p.coil_temperature_coefficient_per_k * (p.coil_temperature_c - 20.0))
        + p.series_resistance_ohm)
    at_rest = inj.state_at(t_rest, 500e5).current_a
    assert at_rest > 0.5
    assert inj.state_at(t_rest + tau_s, 500e5).current_a == pytest.approx(
        at_rest * np.exp(-1.0), rel=1e-9)
    # and the next pulse starts from it
    second = inj.fire(t_rest + 2e-4, 0.3e-3, 500e5)
    assert second.inputs["initial_state"]["current_a"] == pytest.approx(
        _rerun_state_of(first, 2e-4 + t_rest).current_a, rel=1e-9)


def _rerun_state_of(shot, dt):
    inputs = dict(shot.inputs, duration_s=dt, sample_interval_s=None)
    return simulate_shot(**inputs).final_state


def test_the_fast_solver_keeps_a_restart_point_where_the_shot_comes_to_rest():
    for et_s in (0.1e-3, 1e-3):               # one that never opens, one that does
        shot = simulate_shot(et_s, 500e5, restart_points=True)
        assert shot.at_rest
        assert shot.restart_points[-1, 0] == shot.end_time_s
