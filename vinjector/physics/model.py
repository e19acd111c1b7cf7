"""The assembled injector: the paper's four blocks (Fig. 2) as one hybrid system.

State (SI):  s = [i, x, dx/dt, P_W, y, dy/dt, m]
  i current (A), x armature lift (m), P_W working-chamber pressure (Pa), y needle lift (m),
  m injected mass (kg, eq. 10).

Modes (the end stops as modes of their own, not stiff springs):
  armature and needle each SEAT (resting on the seat), FREE (moving) or TOP (resting on the
  lift stop); a resting body has zero velocity and leaves its stop when its net force turns
  away from it. Impacts are inelastic. While both bodies rest on their seats the chamber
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
The pulse edge (t = energizing time) is a breakpoint every solver must step onto exactly;
there it switches the PULSE mode off.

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
N_EVENTS = 3
EV_ARMATURE, EV_NEEDLE, EV_SETTLE = 0, 1, 2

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
 C_PW_OPEN) = range(43)
N_CONSTANTS = 43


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
    c.setflags(write=False)
    return c


@jit
def voltage_v(modes, c):
    """The paper's square control pulse (Fig. 3).

    On or off by mode rather than by time, so a step that ends exactly on the pulse edge
    sees the left-hand value in all its stages.
    """
    if modes[M_PULSE] == 1:
        return c[C_VOLTAGE]
    return 0.0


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
def chamber_net_mass_flow(pw, armature_lift_m, rho_w, c):
    """Inlet minus outlet mass flow of the working chamber (eq. 7's Q_in - Q_out)."""
    pl = c[C_PL]
    rho_in = c[C_RHO_RAIL] if pl >= pw else rho_w
    m_in = chamber.orifice_mass_flow_kg_per_s(c[C_A0], rho_in, pl - pw, c[C_DPT])
    lift = armature_lift_m
    if lift < 0.0:
        lift = 0.0
    open_area = c[C_A1] * lift / c[C_XMAX]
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
    ds[I_CURRENT] = solenoid.current_derivative_a_per_s(voltage_v(modes, c), s[I_CURRENT], c[C_R],
                                                       c[C_L], kf, vx)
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


@jit
def _land(mode_index, i_pos, i_vel, stroke, s, modes):
    """A free body reaches a stop: it stays there with zero velocity (inelastic)."""
    if s[i_pos] < 0.5 * stroke:
        s[i_pos] = 0.0
        modes[mode_index] = SEAT
    else:
        s[i_pos] = stroke
        modes[mode_index] = TOP
    s[i_vel] = 0.0


@jit
def apply_event(kind, s, modes, c):
    """Mode change at an event; returns +1 needle opened, -1 needle closed, 0 otherwise."""
    change = 0
    if kind == EV_ARMATURE:
        if modes[M_ARM] == FREE:
            _land(M_ARM, I_X, I_VX, c[C_XMAX], s, modes)
        else:
            modes[M_ARM] = FREE
            modes[M_SETTLED] = 0
    elif kind == EV_NEEDLE:
        if modes[M_NEEDLE] == FREE:
            _land(M_NEEDLE, I_Y, I_VY, c[C_YMAX], s, modes)
            if modes[M_NEEDLE] == SEAT:
                change = -1
        else:
            if modes[M_NEEDLE] == SEAT:
                change = 1
            modes[M_NEEDLE] = FREE
            modes[M_SETTLED] = 0
    else:
        s[I_PW] = held_chamber_pressure_pa(modes, c)
        modes[M_SETTLED] = 1
    return change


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
    return change


@jit
def at_rest_after_pulse(modes):
    """Nothing can move again: pulse over, both bodies seated, chamber refilled."""
    return (modes[M_PULSE] == 0 and modes[M_ARM] == SEAT and modes[M_NEEDLE] == SEAT
            and modes[M_SETTLED] == 1)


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
