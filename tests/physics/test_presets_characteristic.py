"""The modern presets behave where ECUs operate (issue 10's targets).

Each preset's characteristic is computed once (fast solver, 100 us - 3 ms on a 5 us grid, at
every rail pressure of its range in 100 bar steps: about 10,000 shots, 2 s per preset) and
held to the shape of a real injector's: no dip, a minimum energizing time of 150-300 us that
does not rise with rail pressure, a ballistic step from 0.5 to 3 mg that an ECU can resolve,
a hydraulic delay of 150-450 us, and quantities of the injector's class.
"""

import math

import numpy as np
import pytest

from vinjector import InjectorParameters, simulate_shot
from vinjector.physics import nozzle
from vinjector.physics.presets import preset_info

MODERN = ("passenger-car", "heavy-duty")
GRID_ET_S = np.arange(100, 3000 + 0.5, 5) * 1e-6


def rails_bar(name):
    low, high = preset_info(name).rail_pressure_range_bar
    return np.arange(low, high + 0.5, 100)


class Characteristic:
    """Quantity (mg) and hydraulic delay (s, nan where nothing is injected) per rail
    pressure (rows) and energizing time (columns), through ``simulate_shot``."""

    def __init__(self, params, ets_s, rails_pa) -> None:
        shots = [[simulate_shot(float(et), float(rail), params) for et in ets_s]
                 for rail in rails_pa]
        self.quantity_mg = np.array([[r.quantity_mg for r in row] for row in shots])
        self.hydraulic_delay_s = np.array(
            [[math.nan if r.hydraulic_delay_s is None else r.hydraulic_delay_s for r in row]
             for row in shots])


@pytest.fixture(scope="module", params=MODERN)
def characteristic(request):
    name = request.param
    rails = rails_bar(name)
    return name, rails, Characteristic(InjectorParameters.preset(name), GRID_ET_S, rails * 1e5)


def energizing_time_us(ets, q, quantity_mg):
    """First grid energizing time at which the quantity reaches ``quantity_mg``."""
    reached = np.nonzero(q >= quantity_mg)[0]
    return math.nan if reached.size == 0 else ets[reached[0]] * 1e6


def test_characteristic_never_falls(characteristic):
    name, rails, m = characteristic
    for bar, q in zip(rails, m.quantity_mg):
        highest = np.maximum.accumulate(q)
        dip = highest - q
        bad = np.nonzero(dip > np.maximum(0.01 * highest, 0.05))[0]
        assert bad.size == 0, (
            f"{name} at {bar:.0f} bar: quantity falls by {dip[bad[0]]:.3f} mg at "
            f"{GRID_ET_S[bad[0]] * 1e6:.0f} us")


def test_no_flat_steps(characteristic):
    """Past the first 0.5 mg every 20 us of energizing adds fuel: an ECU can invert the map
    (a plateau, such as a fast drop from peak to hold current would make, cannot)."""
    name, rails, m = characteristic
    lag = 4                                     # 4 grid steps of 5 us
    for bar, q in zip(rails, m.quantity_mg):
        rise = q[lag:] - q[:-lag]
        flat = np.nonzero((q[:-lag] >= 0.5) & (rise < 0.002 * q[:-lag]))[0]
        assert flat.size == 0, (
            f"{name} at {bar:.0f} bar: {rise[flat[0]]:.4f} mg more over 20 us from "
            f"{GRID_ET_S[flat[0]] * 1e6:.0f} us")


def test_minimum_energizing_time(characteristic):
    name, rails, m = characteristic
    minimum = [energizing_time_us(GRID_ET_S, q, 0.1) for q in m.quantity_mg]
    for bar, et in zip(rails, minimum):
        assert 150 <= et <= 300, f"{name} at {bar:.0f} bar: first 0.1 mg at {et} us"
    assert all(b <= a for a, b in zip(minimum, minimum[1:])), (
        f"{name}: minimum energizing time rises with rail pressure: {minimum}")


@pytest.mark.parametrize("bar, at_least_us", [(1600, 25), (400, 80)])
def test_ballistic_step_is_resolvable(characteristic, bar, at_least_us):
    name, rails, m = characteristic
    q = m.quantity_mg[list(rails).index(bar)]
    span = energizing_time_us(GRID_ET_S, q, 3.0) - energizing_time_us(GRID_ET_S, q, 0.5)
    assert span >= at_least_us, f"{name} at {bar} bar: 0.5 -> 3 mg within {span} us"


def test_hydraulic_delay(characteristic):
    name, rails, m = characteristic
    for bar, q, delay in zip(rails, m.quantity_mg, m.hydraulic_delay_s):
        if not 800 <= bar <= 1600:
            continue
        injecting = q >= 0.1
        d_us = delay[injecting] * 1e6
        assert d_us.size and 150 <= d_us.min() and d_us.max() <= 450, (
            f"{name} at {bar:.0f} bar: hydraulic delay {d_us.min():.0f}-{d_us.max():.0f} us")


def test_quantities_of_the_class(characteristic):
    """Pilots of 0.5-3 mg and mains where the class has them (modern-injectors.md: ECU
    tables of 0.5-80 mg, smallest entries at 200-300 us, largest mains at 1-2.5 ms)."""
    name, rails, m = characteristic
    for bar, q in zip(rails, m.quantity_mg):
        pilot = (energizing_time_us(GRID_ET_S, q, 0.5), energizing_time_us(GRID_ET_S, q, 3.0))
        assert 150 <= pilot[0] < pilot[1] <= 700, f"{name} {bar:.0f} bar: pilots at {pilot} us"
        assert energizing_time_us(GRID_ET_S, q, 5.0) <= 1000, f"{name} {bar:.0f} bar"
    full = m.quantity_mg[:, np.argmin(abs(GRID_ET_S - 2.5e-3))]
    by_bar = dict(zip(rails, full))
    if name == "passenger-car":
        assert by_bar[1600] >= 80 and by_bar[2000] <= 120, full     # mains to 80 mg
    else:
        assert by_bar[1600] >= 200, full                            # mains to 200 mg +


def test_nozzle_law_against_spray_a():
    """ECN Spray A (CMT's rate correlation, spray-a-roi.csv of the shared references): one
    0.090 mm hole, Cd 0.89, 1500 bar into 60 bar, n-dodecane 713.13 kg/m3: a plateau of
    2.44-2.66 g/s. The nozzle law gives it, and the passenger-car preset's peak rate at
    1500 bar is Spray A's scaled by flow area and fuel density."""
    area = 0.89 * math.pi / 4 * 0.090e-3 ** 2
    spray_a = nozzle.mass_flow_kg_per_s(area, 713.13, 1500e5, 60e5)
    assert 2.44e-3 <= spray_a <= 2.66e-3
    p = InjectorParameters.preset("passenger-car")
    shot = simulate_shot(2e-3, 1500e5, p)
    holes = (p.nozzle_flow_coefficient * p.nozzle_hole_count * math.pi / 4
             * p.nozzle_hole_diameter_m ** 2)
    rho = p.density_c0_kg_per_m3 + p.density_c1_kg_per_m3_pa * 1500e5 + \
        p.density_c2_kg_per_m3_pa2 * 1500e5 ** 2
    scaled_mg_per_ms = spray_a * holes / area * math.sqrt(
        rho * (1500e5 - p.nozzle_back_pressure_pa) / (713.13 * (1500e5 - 60e5))) * 1e3
    assert shot.peak_rate_mg_per_ms == pytest.approx(scaled_mg_per_ms, rel=0.03)
