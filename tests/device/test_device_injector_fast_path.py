"""The device's injector (``DeviceInjector``: the fast solver's lower-level door, constants
per engine state, buffers reused, a slim ``DeviceShot``) answers bit for bit what
``vinjector.Injector`` (``simulate_shot``) answers, shot after shot, continuations included."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vinjector.device.simulation import DeviceInjector, DeviceShot, ThreadBackend, full_result
from vinjector.errors import ModelRangeError
from vinjector.physics import Injector, InjectorFault, InjectorParameters
from vinjector.physics.presets import preset_names

ANSWERED = ("quantity_mg", "hydraulic_delay_s", "injection_duration_s", "end_of_injection_s",
            "start_of_injection_s", "injected", "end_time_s", "at_rest",
            "peak_rate_mg_per_ms", "steps")


def _same(device_shot, reference) -> None:
    """Every field of the ShotResult equal (floats bit for bit), and what the device reads
    off the slim shot equal to it."""
    result = full_result(device_shot)
    assert dataclasses.replace(result, trace=None) == dataclasses.replace(reference, trace=None)
    assert (result.trace is None) == (reference.trace is None)
    if reference.trace is not None:
        for name, column in reference.trace.columns().items():
            assert np.array_equal(result.trace.columns()[name], column), name
    assert result.to_dict() == reference.to_dict()
    for name in ANSWERED:
        assert getattr(device_shot, name) == getattr(reference, name), name
    assert device_shot.to_dict() == reference.to_dict()


def _pair(preset: str) -> tuple[DeviceInjector, Injector]:
    params = InjectorParameters.preset(preset)
    return DeviceInjector(params), Injector(params)


# (start s, energizing time s, rail Pa, keyword arguments): pulses of one injector in time
# order. Pilot + main with a short dwell (the main starts inside the pilot's shot, from a
# restart point), a pulse starting while the previous one is still energized (inside a
# peak-and-hold drive phase), shots a few ms apart (coil current still decaying), long
# apart (at rest), zero energizing time, and engine-state changes.
PATTERN = [
    (0.0, 0.3e-3, 1600e5, {}),
    (0.6e-3, 1.0e-3, 1600e5, {}),                    # main 0.3 ms after the pilot's end
    (2.5e-3, 0.2e-3, 1600e5, {}),                    # post, inside the main's shot?
    (2.55e-3, 0.5e-3, 1600e5, {}),                   # starts while the post is energized
    (6.0e-3, 0.8e-3, 800e5, {"supply_voltage_v": 13.0}),
    (9.0e-3, 0.8e-3, 800e5, {"fuel_temperature_c": 80.0}),
    (9.4e-3, 0.0, 800e5, {}),                        # no pulse, inside the last shot
    (13.0e-3, 1.2e-3, 1200e5, {"supply_voltage_v": 14.0, "fuel_temperature_c": 60.0}),
    (200e-3, 0.8e-3, 800e5, {}),                     # long after: at rest
    (204e-3, 0.8e-3, 800e5, {}),                     # 4 ms on: round robin at 1000/s x 4
    (204.25e-3, 0.25e-3, 250e5, {}),
    (205.0e-3, 2.0e-3, 2000e5, {}),
]


@pytest.mark.parametrize("preset", preset_names())
def test_fast_path_gives_simulate_shots_numbers_shot_after_shot(preset):
    dev, ref = _pair(preset)
    inside = 0
    previous = None
    for start, et, rail, kwargs in PATTERN:
        a = dev.fire(start, et, rail, **kwargs)
        b = ref.fire(start, et, rail, **kwargs)
        assert isinstance(a, DeviceShot)                 # the fast path, not a fallback
        _same(a, b)
        if previous is not None:
            if start - previous[0] < previous[1].end_time_s:
                inside += 1
        previous = (start, b)
    # the pattern really continues shots from inside the previous one (restart points)
    assert inside >= 3, inside


@pytest.mark.parametrize("preset", ["paper", "passenger-car"])
def test_round_robin_as_the_benchmark_sends(preset):
    """Four injectors, cylinders round robin at 1,000 commands/s (what bench_device sends)."""
    pairs = [_pair(preset) for _ in range(4)]
    for i in range(40):
        dev, ref = pairs[i % 4]
        _same(dev.fire(1.0 + i / 1000.0, 800e-6, 800e5),
              ref.fire(1.0 + i / 1000.0, 800e-6, 800e5))


def test_faults_and_traces_go_through_simulate_shot_and_the_state_carries_over():
    dev, ref = _pair("passenger-car")
    stuck = InjectorFault(needle_stuck="closed")
    steps = [
        (0.0, 0.3e-3, 1600e5, {}),
        (0.6e-3, 1.0e-3, 1600e5, {"fault": InjectorFault(nozzle_flow_loss_pct=20.0)}),
        (1.9e-3, 0.5e-3, 1600e5, {}),                  # fast again, inside the faulted shot
        (2.6e-3, 0.5e-3, 1600e5, {"sample_interval_s": 10e-6}),
        (2.9e-3, 0.5e-3, 1600e5, {}),
        (10e-3, 0.5e-3, 1600e5, {"fault": stuck}),
        (12e-3, 0.5e-3, 1600e5, {"fault": InjectorFault()}),   # no fault: the fast path
    ]
    for start, et, rail, kwargs in steps:
        a = dev.fire(start, et, rail, **kwargs)
        b = ref.fire(start, et, rail, **kwargs)
        fast = "fault" not in kwargs or not kwargs["fault"].any
        fast = fast and "sample_interval_s" not in kwargs
        assert isinstance(a, DeviceShot) == fast
        _same(a, b)
        if "sample_interval_s" in kwargs:
            assert a.trace is not None and len(a.trace) > 10


def test_out_of_range_and_out_of_order_raise_as_simulate_shot_does():
    dev, ref = _pair("passenger-car")
    for args in [(0.0, 25e-3, 800e5), (0.0, 1e-3, 5e5), (0.0, -1e-3, 800e5)]:
        with pytest.raises(ModelRangeError) as expected:
            ref.fire(*args)
        with pytest.raises(ModelRangeError) as got:
            dev.fire(*args)
        assert str(got.value) == str(expected.value)
    for kwargs in [{"supply_voltage_v": 500.0}, {"fuel_temperature_c": -60.0}]:
        with pytest.raises(ModelRangeError) as expected:
            ref.fire(0.0, 1e-3, 800e5, **kwargs)
        with pytest.raises(ModelRangeError) as got:
            dev.fire(0.0, 1e-3, 800e5, **kwargs)
        assert str(got.value) == str(expected.value)
    _same(dev.fire(1.0, 1e-3, 800e5), ref.fire(1.0, 1e-3, 800e5))
    with pytest.raises(ValueError) as expected:
        ref.fire(0.5, 1e-3, 800e5)
    with pytest.raises(ValueError) as got:
        dev.fire(0.5, 1e-3, 800e5)
    assert str(got.value) == str(expected.value)
    # a refused pulse changes nothing: the next one continues as before
    _same(dev.fire(1.001, 1e-3, 800e5), ref.fire(1.001, 1e-3, 800e5))


def test_reset_and_the_thread_backend():
    params = InjectorParameters.preset("heavy-duty")
    backend = ThreadBackend([params, params], "fast")
    ref = Injector(params)
    _same(backend.fire(1, 0.0, 1e-3, 1000e5), ref.fire(0.0, 1e-3, 1000e5))
    _same(backend.fire(1, 1.5e-3, 1e-3, 1000e5), ref.fire(1.5e-3, 1e-3, 1000e5))
    backend.reset(1)
    ref.reset()
    _same(backend.fire(1, 1.6e-3, 1e-3, 1000e5), ref.fire(1.6e-3, 1e-3, 1000e5))


def test_reference_solver_is_simulate_shots_own():
    params = InjectorParameters.preset("paper")
    dev, ref = DeviceInjector(params, solver="reference"), Injector(params, "reference")
    a, b = dev.fire(0.0, 1e-3, 800e5), ref.fire(0.0, 1e-3, 800e5)
    assert not isinstance(a, DeviceShot)
    _same(a, b)


def test_a_device_shot_travels_from_a_child_process_whole():
    """A ProcessBackend's child sends the DeviceShot itself (plain values)."""
    import pickle

    dev, ref = _pair("passenger-car")
    dev.fire(0.0, 0.3e-3, 1600e5)
    ref.fire(0.0, 0.3e-3, 1600e5)
    shot = pickle.loads(pickle.dumps(dev.fire(0.6e-3, 1e-3, 1600e5)))
    assert isinstance(shot, DeviceShot) and not shot.from_memo
    _same(shot, ref.fire(0.6e-3, 1e-3, 1600e5))
    # a shot from the memo says so on the other side too (the device counts it there)
    dev.fire(1.0, 0.3e-3, 1600e5)
    ref.fire(1.0, 0.3e-3, 1600e5)
    again = pickle.loads(pickle.dumps(dev.fire(2.0, 0.3e-3, 1600e5)))
    assert again.from_memo
    _same(again, ref.fire(2.0, 0.3e-3, 1600e5))


# An engine cycle repeated: pilot, main inside the pilot's shot, a shot 4 ms on (at rest,
# current quenched or decaying), the main's pulse at another rail pressure, then the same
# again 150 ms later (every pulse from rest
# repeats one already fired).
REPEATED = [(cycle * 150e-3 + start, et, rail) for cycle in range(3) for start, et, rail in [
    (0.0, 0.28e-3, 400e5), (0.6e-3, 0.6e-3, 400e5), (4.6e-3, 0.6e-3, 400e5),
    (8.6e-3, 0.5e-3, 1600e5), (12.6e-3, 0.6e-3, 1600e5)]]   # (the main's pulse, other rail)


@pytest.mark.parametrize("preset", preset_names())
def test_shots_from_rest_answered_from_the_memo_are_the_integrations_own(preset):
    params = InjectorParameters.preset(preset)
    kept, none_kept, ref = DeviceInjector(params), DeviceInjector(params, shot_memo=0), \
        Injector(params)
    for start, et, rail in REPEATED:
        a, b, c = kept.fire(start, et, rail), none_kept.fire(start, et, rail), \
            ref.fire(start, et, rail)
        _same(a, c)
        _same(b, c)
        # and what follows continues from the same restart points
        probe = start + 0.3e-3
        assert kept.state_at(probe, rail) == none_kept.state_at(probe, rail)
    assert none_kept.memo_hits == 0
    # every pulse that starts at rest with an (energizing time, rail) fired from rest before
    seen, repeats = set(), 0
    for i, (start, et, rail) in enumerate(REPEATED):
        if _starts_at_rest(params, REPEATED[:i], start, rail):
            repeats += (et, rail) in seen
            seen.add((et, rail))
    assert repeats >= 2           # (the paper injector rests least often)
    assert kept.memo_hits == repeats


def _starts_at_rest(params, before, start, rail) -> bool:
    injector = Injector(params)
    for s, et, r in before:
        injector.fire(s, et, r)
    return injector.state_at(start, rail) is None


def test_the_memo_is_bounded_and_its_size_checked():
    params = InjectorParameters.preset("passenger-car")
    dev = DeviceInjector(params, shot_memo=3)
    for i in range(5):
        dev.fire(i * 0.1, (300 + 50 * i) * 1e-6, 800e5)
    assert len(dev._memo) == 3 and dev.memo_hits == 0
    dev.fire(0.5, 300e-6, 800e5)                  # the oldest was let go: integrated again
    assert dev.memo_hits == 0
    dev.fire(0.6, 500e-6, 800e5)                  # still kept
    assert dev.memo_hits == 1
    with pytest.raises(ValueError, match=r"shot_memo = -1 is outside the allowed range"):
        DeviceInjector(params, shot_memo=-1)
    # the reference solver keeps none (it is simulate_shot's own path)
    assert DeviceInjector(params, solver="reference").shot_memo == 0
