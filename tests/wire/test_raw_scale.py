"""``SignalSpec.raw_scale``: a physical value (in any unit) to its signal's clamped raw
integer, as the device sends its results."""

import pytest

from vinjector.wire import ENGINE_STATE, RESULT, RESULT2, Codec, RawScale

CODEC = Codec()


def signal(message, name):
    return CODEC.spec(message).signals[name]


def test_seconds_to_a_signal_in_us_with_not_injected_kept_for_none():
    scale = signal(RESULT, "HydraulicDelay").raw_scale(1e6, "NOT_INJECTED")
    assert isinstance(scale, RawScale)
    assert scale.raw(312.4e-6) == 312
    assert scale.raw(312.6e-6) == 313
    assert scale.raw(None) == 65535
    # saturates below NOT_INJECTED (65535 would say "no injection"), never negative
    assert scale.raw(1.0) == 65534
    assert scale.raw(-5e-6) == 0


def test_a_signal_without_the_missing_choice_saturates_at_its_top():
    scale = signal(RESULT, "Quantity").raw_scale(1.0, "NOT_INJECTED")      # 0.01 mg steps
    assert scale.raw(9.754) == 975
    assert scale.raw(700.0) == 65535
    assert scale.raw(None) == 65535
    assert signal(RESULT2, "InjectionDuration").raw_scale(1e6, "NOT_INJECTED").raw(None) == 65535


def test_an_offset_and_a_choice_above_the_range():
    # FuelTemperature: raw = degC + 40, valid -40..150, 255 = NOT_AVAILABLE
    scale = signal(ENGINE_STATE, "FuelTemperature").raw_scale(1.0, "NOT_AVAILABLE")
    assert scale.raw(20.2) == 60
    assert scale.raw(-60.0) == 0
    assert scale.raw(400.0) == 190            # the range's top, not NOT_AVAILABLE
    assert scale.raw(None) == 255


@pytest.mark.parametrize("message, name, values", [
    (RESULT, "Quantity", [0.0, 1.26, 25.86, 655.35]),
    (ENGINE_STATE, "RailPressure", [0.0, 400.04, 1999.96, 3000.0]),
    (ENGINE_STATE, "SupplyVoltage", [0.2, 13.8, 50.0]),
    (ENGINE_STATE, "FuelTemperature", [-40.0, 21.3, 150.0]),
])
def test_in_range_values_get_the_codecs_raw_value(message, name, values):
    sig = signal(message, name)
    scale = sig.raw_scale()
    for value in values:
        assert scale.raw(value) == sig.to_raw(message, value, check=True), value


@pytest.mark.parametrize("per_unit", [0.0, -1.0, float("nan"), float("inf")])
def test_a_unit_factor_that_is_not_positive_and_finite_is_refused(per_unit):
    with pytest.raises(ValueError, match="per_unit = .* for signal HydraulicDelay"):
        signal(RESULT, "HydraulicDelay").raw_scale(per_unit)
