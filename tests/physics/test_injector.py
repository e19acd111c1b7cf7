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
