"""An injector with a memory: pulses that overlap the previous one continue from its state."""

import pytest

from vinjector import Injector, simulate_shot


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
