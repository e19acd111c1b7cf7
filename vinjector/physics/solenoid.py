"""Solenoid circuit and force map (paper eqs. 2-5).

Eq. 2:  e = R i + d(L i)/dt + e_b          (Kirchhoff, constant L)
Eq. 3:  e_b = K_b dx/dt                     (back e.m.f.)
Eq. 4:  F(x, i) = K_f(x) i                  (force proportional to current)
Eq. 5:  di/dt = (e - R i - F(x, i)/i dx/dt) / L

K_f(x) is the paper's fourth-order polynomial in the armature lift. Taking K_b(x) = K_f(x)
= F/i is what energy conservation asks for (flux linkage L i + Phi(x) with dPhi/dx = K_f),
and it is exactly the F/i of eq. 5.
"""

from vinjector.physics._jit import jit


@jit
def coil_resistance_ohm(resistance_20c_ohm, series_ohm, alpha_per_k, coil_temperature_c):
    """The coil part follows its temperature (copper); the series part does not."""
    return resistance_20c_ohm * (1.0 + alpha_per_k * (coil_temperature_c - 20.0)) + series_ohm


@jit
def force_constant_n_per_a(lift_m, stroke_m, kf0, c1, c2, c3, c4):
    """K_f(x) = K_f0 (1 + c1 s + c2 s^2 + c3 s^3 + c4 s^4), s = x / stroke (eq. 4)."""
    s = lift_m / stroke_m
    return kf0 * (1.0 + s * (c1 + s * (c2 + s * (c3 + s * c4))))


@jit
def current_derivative_a_per_s(voltage_v, current_a, resistance_ohm, inductance_h,
                               back_emf_constant, armature_velocity_m_per_s):
    """Eq. 5 with K_b = F/i = K_f(x)."""
    return (voltage_v - resistance_ohm * current_a
            - back_emf_constant * armature_velocity_m_per_s) / inductance_h
