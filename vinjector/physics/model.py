"""The assembled injector: the paper's four blocks (Fig. 2) as one hybrid system.

State (SI):  s = [i, x, dx/dt, P_W, y, dy/dt, m]
  i current (A), x armature lift (m), P_W working-chamber pressure (Pa), y needle lift (m),
  m injected mass (kg, eq. 10).

Modes (the end stops as modes of their own, not stiff springs):
  armature and needle each SEAT (resting on the seat), FREE (moving) or TOP (resting on the
  lift stop); a resting body has zero velocity and leaves its stop when its net force turns
  away from it. An impact rebounds with the stop's coefficient of restitution (the body
  stays FREE with its velocity reversed and scaled) unless it is slower than
  ``impact_rest_velocity_m_per_s`` or the coefficient is 0 (the paper's inelastic stops):
  then the body rests. While both bodies rest on their seats the chamber
  refills from the rail; once P_L - P_W is below ``SETTLE_FRACTION`` P_L it is taken as
  equal to P_L (SETTLED), which removes the one stiff component of a closed injector. The
  same holds whenever both bodies rest on stops (an open injector on its plateau): the
  chamber then relaxes, with a time constant of microseconds, to the pressure where inflow
  equals outflow, and once that close to it is held there until a body
  moves again.

Events are zero crossings, from positive to non-positive, of ``event_values``:
  0: armature  FREE: min(x, x_max - x); SEAT: -F(x=0); TOP: F(x=x_max)
  1: needle    same with y and Y_max
  2: settling  |P_eq - P_W| - SETTLE_FRACTION P_L while both bodies rest on stops
  3: current   peak-and-hold only: the current reaching the peak (boost), the hold level
               (drop, rise) or zero (quench)
The drive's clock edges (``next_breakpoint_s``: the end of energizing, and with
peak-and-hold the end of the peak) are breakpoints every solver must step onto exactly;
there ``switch_at_breakpoint`` changes the drive phase (M_PULSE).

Every solver integrates ``rhs`` between events and calls ``handle_event`` at each; that is
the contract in ``solvers/base.py``.
"""

from __future__ import annotations

import math

import numpy as np

from vinjector.physics import armature, chamber, fuel, needle, nozzle, solenoid
from vinjector.physics._jit import jit
from vinjector.physics.parameters import InjectorParameters

N_STATE = 7
I_CURRENT, I_X, I_VX, I_PW, I_Y, I_VY, I_MASS = range(N_STATE)
STATE_NAMES = ("current_a", "armature_lift_m", "armature_velocity_m_per_s",
               "chamber_pressure_pa", "needle_lift_m", "needle_velocity_m_per_s",
               "injected_mass_kg")

SEAT, FREE, TOP = 0, 1, 2
N_MODES = 4
M_ARM, M_NEEDLE, M_SETTLED, M_PULSE = range(N_MODES)
N_EVENTS = 4
EV_ARMATURE, EV_NEEDLE, EV_SETTLE, EV_CURRENT = 0, 1, 2, 3

# Drive phases (M_PULSE). The paper's square pulse uses ON (supply voltage) and OFF (coil
# short-circuited through its resistance). Peak-and-hold: ON is the boost up to the peak
# current, PEAK and HOLD hold a current (an ideal chopper: di/dt = 0), DROP clamps down to
# the hold current, RISE drives the supply voltage up to it, QUENCH clamps to zero at the end
# of energizing, OPEN is the open circuit after it (no current can flow back: a diode).
(PULSE_OFF, PULSE_ON, PULSE_PEAK, PULSE_DROP, PULSE_RISE, PULSE_HOLD, PULSE_QUENCH,
 PULSE_OPEN) = range(8)

# Within this fraction of rail pressure of its balance the chamber is held there: 0.05 bar at
# 500 bar, far below anything the bodies' forces notice, and well above the solvers'
# integration noise (fast solver rtol 1e-5: ten times smaller), so that a chamber at rest
# is always found at rest.
SETTLE_FRACTION = 1e-4

# A needle flight lower than this (a flutter on the seat when it lands at force balance)
# does not count as an injection of its own: end of injection stays at the first landing.
NEGLIGIBLE_LIFT_M = 1e-8

# Needle lock (fault "needle stuck")
LOCK_NONE, LOCK_CLOSED, LOCK_OPEN = 0, 1, 2

# --- derived constants handed to the compiled code -----------------------------------
(C_VOLTAGE, C_ET, C_R, C_L, C_KF0, C_F1, C_F2, C_F3, C_F4, C_FORCE_SCALE,
 C_M1, C_XMAX, C_K1, C_F1PRE, C_D1, C_S1, C_A0, C_A1, C_V0, C_PR, C_PL, C_PB,
 C_M2, C_AP, C_AG, C_AS, C_SEAT_PER_LIFT, C_AH, C_K2, C_F2PRE, C_D2, C_YMAX,
 C_B0, C_B1, C_B2, C_RHO0, C_RHO1, C_RHO2, C_RHO_T, C_DPT, C_LOCK, C_RHO_RAIL,
 C_PW_OPEN, C_IPEAK, C_VBOOST, C_TPEAK, C_IHOLD, C_VCLAMP, C_E_ARM_SEAT, C_E_ARM_TOP,
 C_E_NEEDLE_SEAT, C_E_NEEDLE_TOP, C_V_STICK, C_CURTAIN_PER_LIFT, C_RTOL,
 C_DROP_FRACTION) = range(56)
N_CONSTANTS = 56


def derive_constants(params: InjectorParameters, *, energizing_time_s: float,
                     rail_pressure_pa: float, supply_voltage_v: float,
                     fuel_temperature_c: float, coil_temperature_c: float,
                     coil_open: bool = False, coil_short: bool = False,
                     needle_lock: int = LOCK_NONE,
                     nozzle_flow_loss_fraction: float = 0.0) -> np.ndarray:
    """Areas, resistances and the like, computed once per shot (not once per step)."""
    p = params
    c = _parameter_constants(p, nozzle_flow_loss_fraction).copy()
    c[C_VOLTAGE] = 0.0 if coil_open else supply_voltage_v
    c[C_ET] = energizing_time_s
    coil = 0.0 if coil_short else p.coil_resistance_20c_ohm
    c[C_R] = solenoid.coil_resistance_ohm(coil, p.series_resistance_ohm,
                                          p.coil_temperature_coefficient_per_k,
                                          coil_temperature_c)
    c[C_PL] = rail_pressure_pa
    c[C_RHO_T] = 1.0 - p.fuel_thermal_expansion_per_k * (fuel_temperature_c
                                                         - p.fuel_reference_temperature_c)
    c[C_LOCK] = float(needle_lock)
    # A shorted winding carries current but makes no flux across the gap.
    c[C_FORCE_SCALE] = 0.0 if coil_short else 1.0
    c[C_RHO_RAIL] = fuel.density_kg_per_m3(rail_pressure_pa, c[C_RHO0], c[C_RHO1], c[C_RHO2],
                                           c[C_RHO_T])
    # The armature rests only on its seat or its stop, so the held chamber pressure is one
    # of two values: rail pressure, or this one.
    c[C_PW_OPEN] = equilibrium_chamber_pressure_pa(c[C_XMAX], c)
    # Peak-and-hold (C_IPEAK > 0); an open coil carries nothing whatever the driver does.
    c[C_IPEAK] = p.drive_peak_current_a
    c[C_VBOOST] = 0.0 if coil_open else p.drive_boost_voltage_v
    c[C_TPEAK] = p.drive_peak_time_s
    c[C_IHOLD] = p.drive_hold_current_a
    c[C_VCLAMP] = 0.0 if coil_open else p.drive_clamp_voltage_v
    c[C_DROP_FRACTION] = p.drive_drop_clamp_fraction
    return c


_CONSTANTS_CACHE: dict[tuple[int, float], tuple[InjectorParameters, np.ndarray]] = {}


def _parameter_constants(p: InjectorParameters, nozzle_flow_loss_fraction: float
                         ) -> np.ndarray:
    # Keyed by identity: hashing a 50-field dataclass per shot cost more than the shot's
    # own set-up. The entry keeps the parameter set alive, so its id cannot be reused.
    key = (id(p), nozzle_flow_loss_fraction)
    entry = _CONSTANTS_CACHE.get(key)
    if entry is not None and entry[0] is p:
        return entry[1]
    if len(_CONSTANTS_CACHE) >= 256:
        _CONSTANTS_CACHE.clear()
    c = _compute_parameter_constants(p, nozzle_flow_loss_fraction)
    _CONSTANTS_CACHE[key] = (p, c)
    return c


def _compute_parameter_constants(p: InjectorParameters, nozzle_flow_loss_fraction: float
                                 ) -> np.ndarray:
    """The part of the constants that depends on the parameter set only."""
    c = np.zeros(N_CONSTANTS)
    c[C_L] = p.coil_inductance_h
    c[C_KF0] = p.force_constant_n_per_a
    c[C_F1], c[C_F2], c[C_F3], c[C_F4] = (p.force_map_c1, p.force_map_c2, p.force_map_c3,
                                          p.force_map_c4)
    c[C_M1] = p.armature_mass_kg
    c[C_XMAX] = p.armature_stroke_m
    c[C_K1] = p.armature_spring_rate_n_per_m
    c[C_F1PRE] = p.armature_spring_preload_n
    c[C_D1] = p.armature_damping_n_s_per_m
    c[C_S1] = math.pi / 4 * p.valve_seat_diameter_m ** 2
    c[C_A0] = p.inlet_flow_coefficient * math.pi / 4 * p.inlet_orifice_diameter_m ** 2
    c[C_A1] = p.outlet_flow_coefficient * math.pi / 4 * p.outlet_orifice_diameter_m ** 2
    c[C_V0] = p.chamber_dead_volume_m3
    c[C_PR] = p.return_pressure_pa
    c[C_PB] = p.nozzle_back_pressure_pa
    c[C_M2] = p.needle_mass_kg
    c[C_AP] = math.pi / 4 * p.control_piston_diameter_m ** 2
    c[C_AG] = math.pi / 4 * p.needle_guide_diameter_m ** 2
    c[C_AS] = math.pi / 4 * p.needle_seat_diameter_m ** 2
    c[C_SEAT_PER_LIFT] = (p.nozzle_flow_coefficient * math.pi * p.needle_seat_diameter_m
                          * math.sin(math.radians(p.needle_seat_half_angle_deg)))
    c[C_AH] = (p.nozzle_flow_coefficient * p.nozzle_hole_count * math.pi / 4
               * p.nozzle_hole_diameter_m ** 2 * (1.0 - nozzle_flow_loss_fraction))
    c[C_K2] = p.needle_spring_rate_n_per_m
    c[C_F2PRE] = p.needle_spring_preload_n
    c[C_D2] = p.needle_damping_n_s_per_m
    c[C_YMAX] = p.needle_stroke_m
    c[C_B0], c[C_B1], c[C_B2] = p.bulk_modulus_c0_pa, p.bulk_modulus_c1, p.bulk_modulus_c2_per_pa
    c[C_RHO0], c[C_RHO1], c[C_RHO2] = (p.density_c0_kg_per_m3, p.density_c1_kg_per_m3_pa,
                                       p.density_c2_kg_per_m3_pa2)
    c[C_DPT] = p.orifice_transition_pressure_pa
    c[C_E_ARM_SEAT] = p.armature_seat_restitution_coefficient
    c[C_E_ARM_TOP] = p.armature_stop_restitution_coefficient
    c[C_E_NEEDLE_SEAT] = p.needle_seat_restitution_coefficient
    c[C_E_NEEDLE_TOP] = p.needle_stop_restitution_coefficient
    c[C_V_STICK] = p.impact_rest_velocity_m_per_s
    c[C_CURTAIN_PER_LIFT] = (p.valve_curtain_flow_coefficient * math.pi
                             * p.valve_seat_diameter_m)
    c[C_RTOL] = p.fast_solver_relative_tolerance_fraction
    c.setflags(write=False)
    return c


@jit
def voltage_v(modes, c):
    """The drive voltage of the phases that drive a voltage (the paper's square pulse,
    Fig. 3: supply voltage while on, 0 after).

    By mode rather than by time, so a step that ends exactly on the pulse edge sees the
    left-hand value in all its stages.
    """
    phase = modes[M_PULSE]
    if phase == PULSE_ON:
        return c[C_VBOOST] if c[C_IPEAK] > 0.0 else c[C_VOLTAGE]
    if phase == PULSE_RISE:
        return c[C_VOLTAGE]
    if phase == PULSE_DROP:
        return -c[C_VCLAMP] * c[C_DROP_FRACTION]
    if phase == PULSE_QUENCH:
        return -c[C_VCLAMP]
    return 0.0


@jit
def current_held(modes):
    """The driver holds the current (PEAK, HOLD) or the circuit is open (OPEN)."""
    phase = modes[M_PULSE]
    return phase == PULSE_PEAK or phase == PULSE_HOLD or phase == PULSE_OPEN


@jit
def pulse_on(modes):
    """Energizing (any drive phase before the end of the energizing time)."""
    return PULSE_ON <= modes[M_PULSE] <= PULSE_HOLD


@jit
def coil_voltage_v(s, modes, c):
    """What the driver applies across the coil: for a held current, what holding it takes
    (R i + back e.m.f.; the average of the chopped voltage); for the trace."""
    phase = modes[M_PULSE]
    if phase == PULSE_PEAK or phase == PULSE_HOLD:
        kf = solenoid.force_constant_n_per_a(s[I_X], c[C_XMAX], c[C_KF0], c[C_F1], c[C_F2],
                                             c[C_F3], c[C_F4]) * c[C_FORCE_SCALE]
        vx = s[I_VX] if modes[M_ARM] == FREE else 0.0
        return c[C_R] * s[I_CURRENT] + kf * vx
    return voltage_v(modes, c)


@jit
def current_event_value(s, modes, c):
    """Event function of the drive: the current reaching what ends its phase."""
    if c[C_IPEAK] <= 0.0:
        return 1.0
    phase = modes[M_PULSE]
    i = s[I_CURRENT]
    scale = c[C_IPEAK]
    if phase == PULSE_ON:
        return (c[C_IPEAK] - i) / scale
    if phase == PULSE_DROP:
        return (i - c[C_IHOLD]) / scale
    if phase == PULSE_RISE:
        return (c[C_IHOLD] - i) / scale
    if phase == PULSE_QUENCH:
        return i / scale
    return 1.0


@jit
def _advance_drive(s, modes, c):
    phase = modes[M_PULSE]
    if phase == PULSE_ON:
        modes[M_PULSE] = PULSE_PEAK
        s[I_CURRENT] = c[C_IPEAK]
    elif phase == PULSE_DROP or phase == PULSE_RISE:
        modes[M_PULSE] = PULSE_HOLD
        s[I_CURRENT] = c[C_IHOLD]
    elif phase == PULSE_QUENCH:
        modes[M_PULSE] = PULSE_OPEN
        s[I_CURRENT] = 0.0


@jit
def settle_drive(s, modes, c):
    """A drive phase whose end already holds (its event function is not positive) moves
    on at once: no crossing would ever be seen."""
    for _ in range(4):
        if current_event_value(s, modes, c) > 0.0:
            return
        _advance_drive(s, modes, c)


@jit
def next_breakpoint_s(modes, c):
    """The next time at which the drive changes by the clock (peak time, end of
    energizing), from the start of energizing; inf when none is ahead."""
    phase = modes[M_PULSE]
    if PULSE_ON <= phase <= PULSE_HOLD:
        if (c[C_IPEAK] > 0.0 and (phase == PULSE_ON or phase == PULSE_PEAK)
                and c[C_TPEAK] < c[C_ET]):
            return c[C_TPEAK]
        return c[C_ET]
    return math.inf


@jit
def switch_at_breakpoint(t, s, modes, c):
    """The drive's change at a breakpoint reached at ``t``; True if the phase changed."""
    phase = modes[M_PULSE]
    if not PULSE_ON <= phase <= PULSE_HOLD:
        return False
    if t >= c[C_ET]:
        if c[C_IPEAK] > 0.0:
            modes[M_PULSE] = PULSE_QUENCH
        else:
            modes[M_PULSE] = PULSE_OFF
    elif (c[C_IPEAK] > 0.0 and (phase == PULSE_ON or phase == PULSE_PEAK)
          and t >= c[C_TPEAK]):
        modes[M_PULSE] = PULSE_DROP if s[I_CURRENT] > c[C_IHOLD] else PULSE_RISE
    else:
        return False
    settle_drive(s, modes, c)
    return True


@jit
def density(pressure_pa, c):
    return fuel.density_kg_per_m3(pressure_pa, c[C_RHO0], c[C_RHO1], c[C_RHO2], c[C_RHO_T])


@jit
def armature_force_n(s, c, velocity):
    kf = solenoid.force_constant_n_per_a(s[I_X], c[C_XMAX], c[C_KF0], c[C_F1], c[C_F2],
                                         c[C_F3], c[C_F4])
    magnetic = kf * c[C_FORCE_SCALE] * s[I_CURRENT]
    hydraulic = armature.hydraulic_force_n(s[I_PW], c[C_PR], c[C_S1], s[I_X], c[C_XMAX])
    return armature.net_force_n(magnetic, hydraulic, s[I_X], velocity, c[C_M1], c[C_K1],
                                c[C_F1PRE], c[C_D1])


@jit
def needle_force_n(s, c, velocity):
    seat = nozzle.seat_flow_area_m2(s[I_Y], c[C_SEAT_PER_LIFT])
    sac = nozzle.sac_pressure_pa(c[C_PL], c[C_PB], seat, c[C_AH])
    return needle.net_force_n(c[C_PL], sac, s[I_PW], s[I_Y], velocity, c[C_AG], c[C_AS],
                              c[C_AP], c[C_M2], c[C_K2], c[C_F2PRE], c[C_D2])


@jit
def injection_rate_kg_per_s(s, c):
    seat = nozzle.seat_flow_area_m2(s[I_Y], c[C_SEAT_PER_LIFT])
    area = nozzle.effective_flow_area_m2(seat, c[C_AH])
    return nozzle.mass_flow_kg_per_s(area, c[C_RHO_RAIL], c[C_PL], c[C_PB])


@jit
def outlet_flow_area_m2(lift_m, c):
    """The control valve's outlet flow area (times its flow coefficient) at this lift.

    The paper: the outlet orifice S1 opens in proportion to x / x_max. A ball-seat valve
    (``valve_curtain_flow_coefficient`` > 0): the seat curtain pi d_seat x is the smaller
    passage at small lift, until it exceeds the orifice's area, which then limits the flow.
    """
    if c[C_CURTAIN_PER_LIFT] > 0.0:
        return min(c[C_A1], c[C_CURTAIN_PER_LIFT] * lift_m)
    return c[C_A1] * lift_m / c[C_XMAX]


@jit
def chamber_net_mass_flow(pw, armature_lift_m, rho_w, c):
    """Inlet minus outlet mass flow of the working chamber (eq. 7's Q_in - Q_out)."""
    pl = c[C_PL]
    rho_in = c[C_RHO_RAIL] if pl >= pw else rho_w
    m_in = chamber.orifice_mass_flow_kg_per_s(c[C_A0], rho_in, pl - pw, c[C_DPT])
    lift = armature_lift_m
    if lift < 0.0:
        lift = 0.0
    open_area = outlet_flow_area_m2(lift, c)
    rho_out = rho_w if pw >= c[C_PR] else density(c[C_PR], c)
    m_out = chamber.orifice_mass_flow_kg_per_s(open_area, rho_out, pw - c[C_PR], c[C_DPT])
    return m_in - m_out


@jit
def equilibrium_chamber_pressure_pa(armature_lift_m, c):
    """Where inflow equals outflow with the armature held at this lift (bisection: the net
    flow falls monotonically with the chamber pressure)."""
    if armature_lift_m <= 0.0:
        return c[C_PL]
    low = min(c[C_PR], c[C_PL])
    high = c[C_PL]
    for _ in range(60):
        mid = 0.5 * (low + high)
        if chamber_net_mass_flow(mid, armature_lift_m, density(mid, c), c) > 0.0:
            low = mid
        else:
            high = mid
        if high - low < 1e-3:
            break
    return 0.5 * (low + high)


@jit
def held_chamber_pressure_pa(modes, c):
    """The chamber's balance pressure with the armature resting on its seat or its stop."""
    return c[C_PL] if modes[M_ARM] == SEAT else c[C_PW_OPEN]


@jit
def rhs(t, s, modes, c, ds):
    """ds = d s / dt in the given modes (eqs. 5-10)."""
    # Solenoid circuit (eq. 5): the back e.m.f. uses the same K_f(x) as the force.
    kf = solenoid.force_constant_n_per_a(s[I_X], c[C_XMAX], c[C_KF0], c[C_F1], c[C_F2],
                                         c[C_F3], c[C_F4]) * c[C_FORCE_SCALE]
    vx = s[I_VX] if modes[M_ARM] == FREE else 0.0
    if current_held(modes):
        ds[I_CURRENT] = 0.0
    else:
        ds[I_CURRENT] = solenoid.current_derivative_a_per_s(voltage_v(modes, c), s[I_CURRENT],
                                                           c[C_R], c[C_L], kf, vx)
    # Armature (eq. 6)
    if modes[M_ARM] == FREE:
        ds[I_X] = vx
        ds[I_VX] = armature_force_n(s, c, vx) / c[C_M1]
    else:
        ds[I_X] = 0.0
        ds[I_VX] = 0.0
    # Needle (eq. 8)
    vy = s[I_VY] if modes[M_NEEDLE] == FREE else 0.0
    if modes[M_NEEDLE] == FREE:
        ds[I_Y] = vy
        ds[I_VY] = needle_force_n(s, c, vy) / c[C_M2]
    else:
        ds[I_Y] = 0.0
        ds[I_VY] = 0.0
    # Working chamber (eq. 7)
    if modes[M_SETTLED] == 1:
        ds[I_PW] = 0.0
    else:
        pw = s[I_PW]
        rho_w = density(pw, c)
        m_net = chamber_net_mass_flow(pw, s[I_X], rho_w, c)
        beta = fuel.bulk_modulus_pa(pw, c[C_B0], c[C_B1], c[C_B2])
        volume = chamber.chamber_volume_m3(c[C_V0], c[C_AP], s[I_Y])
        ds[I_PW] = chamber.pressure_derivative_pa_per_s(beta, rho_w, volume, m_net, 0.0,
                                                        c[C_AP], vy)
    # Nozzle (eqs. 9-10)
    ds[I_MASS] = injection_rate_kg_per_s(s, c)


# A free body's event fires once it is this far past a stop: a body just released sits
# exactly on the stop, and must not be taken as landing again before it has moved at all.
CONTACT_TOLERANCE_M = 1e-13


@jit
def _body_event(mode, position, stroke, force_at_rest):
    if mode == FREE:
        return (min(position, stroke - position) + CONTACT_TOLERANCE_M) / stroke
    if mode == SEAT:
        return -force_at_rest
    return force_at_rest


@jit
def event_values(s, modes, c, g):
    """Event functions; an event happens where one crosses from > 0 to <= 0."""
    g[EV_ARMATURE] = _body_event(modes[M_ARM], s[I_X], c[C_XMAX],
                                 armature_force_n(s, c, 0.0) if modes[M_ARM] != FREE else 0.0)
    if c[C_LOCK] != LOCK_NONE:
        g[EV_NEEDLE] = 1.0
    else:
        g[EV_NEEDLE] = _body_event(modes[M_NEEDLE], s[I_Y], c[C_YMAX],
                                   needle_force_n(s, c, 0.0) if modes[M_NEEDLE] != FREE
                                   else 0.0)
    if modes[M_ARM] != FREE and modes[M_NEEDLE] != FREE and modes[M_SETTLED] == 0:
        g[EV_SETTLE] = (abs(held_chamber_pressure_pa(modes, c) - s[I_PW])
                        - SETTLE_FRACTION * c[C_PL])
    else:
        g[EV_SETTLE] = 1.0
    g[EV_CURRENT] = current_event_value(s, modes, c)


@jit
def _land(mode_index, i_pos, i_vel, stroke, e_seat, e_top, v_stick, s, modes):
    """A free body reaches a stop. It rebounds with ``e`` times its impact speed (the
    coefficient of restitution of that stop) and stays free; an impact slower than
    ``v_stick``, or on an inelastic stop (e = 0, the paper), leaves it resting there with
    zero velocity. Returns True for a rebound.

    Each rebound is e times slower than the impact before it, so a body pressed onto a
    stop comes to rest after at most log(v_stick / v_impact) / log(e) bounces: the
    integrator never chatters.
    """
    on_seat = s[i_pos] < 0.5 * stroke
    e = e_seat if on_seat else e_top
    v = s[i_vel]
    s[i_pos] = 0.0 if on_seat else stroke
    if e > 0.0 and abs(v) > v_stick:
        s[i_vel] = -e * v
        return True
    modes[mode_index] = SEAT if on_seat else TOP
    s[i_vel] = 0.0
    return False


@jit
def apply_event(kind, s, modes, c):
    """Mode change at an event; returns +1 needle opened, -1 needle closed, 0 otherwise."""
    change = 0
    if kind == EV_ARMATURE:
        if modes[M_ARM] == FREE:
            _land(M_ARM, I_X, I_VX, c[C_XMAX], c[C_E_ARM_SEAT], c[C_E_ARM_TOP],
                  c[C_V_STICK], s, modes)
        else:
            modes[M_ARM] = FREE
            modes[M_SETTLED] = 0
    elif kind == EV_NEEDLE:
        if modes[M_NEEDLE] == FREE:
            _land(M_NEEDLE, I_Y, I_VY, c[C_YMAX], c[C_E_NEEDLE_SEAT], c[C_E_NEEDLE_TOP],
                  c[C_V_STICK], s, modes)
            if modes[M_NEEDLE] == SEAT:
                change = -1
        else:
            if modes[M_NEEDLE] == SEAT:
                change = 1
            modes[M_NEEDLE] = FREE
            modes[M_SETTLED] = 0
    elif kind == EV_SETTLE:
        s[I_PW] = held_chamber_pressure_pa(modes, c)
        modes[M_SETTLED] = 1
    else:
        _advance_drive(s, modes, c)
    return change


@jit
def rebounded(kind, s, modes):
    """After ``handle_event(kind, ...)``: the body of that event rebounded off its stop (it
    is free and moving; a body released from rest starts with zero velocity)."""
    if kind == EV_ARMATURE:
        return modes[M_ARM] == FREE and s[I_VX] != 0.0
    if kind == EV_NEEDLE:
        return modes[M_NEEDLE] == FREE and s[I_VY] != 0.0
    return False


@jit
def resolve_resting(s, modes, c):
    """After a mode change at one instant: a resting body whose force already points away
    from its stop leaves it at once. Returns the needle change as ``apply_event`` does."""
    change = 0
    g = np.empty(N_EVENTS)
    for _ in range(4):
        event_values(s, modes, c, g)
        moved = False
        if modes[M_ARM] != FREE and g[EV_ARMATURE] < 0.0:
            apply_event(EV_ARMATURE, s, modes, c)
            moved = True
        if modes[M_NEEDLE] != FREE and g[EV_NEEDLE] < 0.0:
            change += apply_event(EV_NEEDLE, s, modes, c)
            moved = True
        if not moved:
            break
    return change


@jit
def settle_if_due(s, modes, c):
    """After a mode change: a chamber already within the settling band is held at once (its
    event function starts below zero, so no crossing would ever be seen)."""
    g = np.empty(N_EVENTS)
    event_values(s, modes, c, g)
    if g[EV_SETTLE] <= 0.0:
        apply_event(EV_SETTLE, s, modes, c)


@jit
def handle_event(kind, restick, s, modes, c):
    """Everything a solver does at a located event: the mode change, a resting body that
    leaves at once, a chamber already settled. Returns the needle change (+1 opened, -1
    closed). ``restick``: a body that went straight back into the stop it was released
    from stays there (no immediate release)."""
    change = apply_event(kind, s, modes, c)
    if not restick:
        change += resolve_resting(s, modes, c)
    settle_if_due(s, modes, c)
    settle_drive(s, modes, c)
    return change


@jit
def at_rest_after_pulse(modes):
    """Nothing can move again: pulse over, both bodies seated, chamber refilled."""
    return ((modes[M_PULSE] == PULSE_OFF or modes[M_PULSE] == PULSE_OPEN)
            and modes[M_ARM] == SEAT and modes[M_NEEDLE] == SEAT and modes[M_SETTLED] == 1)


MAX_STEP_MOVING_S = 50e-6     # keeps a step from jumping over a brief touch of a stop
MAX_STEP_RESTING_S = 1e-3     # both bodies on stops, chamber held: only the current moves


@jit
def max_step_s(modes):
    if modes[M_ARM] != FREE and modes[M_NEEDLE] != FREE and modes[M_SETTLED] == 1:
        return MAX_STEP_RESTING_S
    return MAX_STEP_MOVING_S


def rest_state(rail_pressure_pa: float) -> np.ndarray:
    s = np.zeros(N_STATE)
    s[I_PW] = rail_pressure_pa
    return s
