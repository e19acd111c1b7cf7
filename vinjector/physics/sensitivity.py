"""The paper's Table 2 recomputed: normalised sensitivities of delay, duration and quantity.

S = (dY / Y) / (dX / X), by central differences of +-``STEP`` around the paper's 5 ms,
500 bar shot (the pulse of its Figs. 3-8; the paper does not say which pulse it used).
Inputs as the paper defines them:

- ``k1``: armature (solenoid) spring, ``k2``: needle spring. In the paper's eqs. 6 and 8 a
  spring force is k (x0 + x) with a fixed pre-compression x0, so the preload k x0 scales with
  the rate: both are scaled;
- ``dp``: control piston diameter, "a complex parameter": the piston area follows it, and so
  do the needle-and-piston mass and the working-chamber volume (both taken proportional to
  dp^2, the chamber being a bore of the piston's diameter);
- ``Ts``: coil temperature, perturbed on the absolute (kelvin) scale, since a relative
  change of a Celsius temperature has no physical meaning.
"""

from __future__ import annotations

from dataclasses import dataclass

from vinjector.physics.parameters import InjectorParameters
from vinjector.physics.shot import simulate_shot

STEP = 0.01                   # relative perturbation, each side
PULSE_S = 5e-3
RAIL_PRESSURE_PA = 500e5
INPUTS = ("k1", "k2", "dp", "Ts")
OUTPUTS = ("injection_delay", "injection_duration", "injection_quantity")
KELVIN = 273.15


def perturbed(params: InjectorParameters, name: str, factor: float) -> InjectorParameters:
    if name == "k1":
        return params.replace(
            armature_spring_rate_n_per_m=params.armature_spring_rate_n_per_m * factor,
            armature_spring_preload_n=params.armature_spring_preload_n * factor)
    if name == "k2":
        return params.replace(
            needle_spring_rate_n_per_m=params.needle_spring_rate_n_per_m * factor,
            needle_spring_preload_n=params.needle_spring_preload_n * factor)
    if name == "dp":
        return params.replace(
            control_piston_diameter_m=params.control_piston_diameter_m * factor,
            needle_mass_kg=params.needle_mass_kg * factor ** 2,
            chamber_dead_volume_m3=params.chamber_dead_volume_m3 * factor ** 2)
    if name == "Ts":
        kelvin = (params.coil_temperature_c + KELVIN) * factor
        return params.replace(coil_temperature_c=kelvin - KELVIN)
    raise ValueError(f"sensitivity input {name!r} is not one of {', '.join(INPUTS)}")


def _outputs(params: InjectorParameters, pulse_s: float, rail_pressure_pa: float
             ) -> dict[str, float]:
    r = simulate_shot(pulse_s, rail_pressure_pa, params)
    if not r.injected or r.injection_duration_s is None:
        raise ValueError(f"the {pulse_s * 1e3:g} ms pulse at {rail_pressure_pa / 1e5:g} bar "
                         "does not inject; sensitivities need a shot that does")
    return {"injection_delay": r.hydraulic_delay_s,
            "injection_duration": r.injection_duration_s,
            "injection_quantity": r.quantity_mg}


@dataclass
class SensitivityTable:
    values: dict[str, dict[str, float]]       # output -> input -> S
    pulse_s: float
    rail_pressure_pa: float
    step: float
    nominal: dict[str, float]


def sensitivity_table(params: InjectorParameters, pulse_s: float = PULSE_S,
                      rail_pressure_pa: float = RAIL_PRESSURE_PA, step: float = STEP
                      ) -> SensitivityTable:
    nominal = _outputs(params, pulse_s, rail_pressure_pa)
    values: dict[str, dict[str, float]] = {out: {} for out in OUTPUTS}
    for name in INPUTS:
        up = _outputs(perturbed(params, name, 1 + step), pulse_s, rail_pressure_pa)
        down = _outputs(perturbed(params, name, 1 - step), pulse_s, rail_pressure_pa)
        for out in OUTPUTS:
            values[out][name] = (up[out] - down[out]) / (2 * step) / nominal[out]
    return SensitivityTable(values, pulse_s, rail_pressure_pa, step, nominal)
