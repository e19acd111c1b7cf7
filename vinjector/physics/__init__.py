"""The injector physics: the paper's CRI model block by block.

- ``solenoid``  eqs. 2-5   coil circuit with back e.m.f., force map F(x, i)
- ``armature``  eq. 6      solenoid plunger dynamics
- ``chamber``   eq. 7      working-chamber mass balance
- ``needle``    eq. 8      needle / control piston force balance
- ``nozzle``    eqs. 9-10  nozzle flow and quantity
- ``fuel``                 bulk modulus and density against pressure
- ``model``                the blocks assembled into one hybrid system (end stops as modes)
- ``solvers``              ``reference`` (scipy solve_ivp, Radau) and ``fast`` (numba DOPRI5)
- ``parameters``           the parameter set as data, each value with its source
- ``shot``                 ``simulate_shot``, the one door in, and ``Injector``
"""

from vinjector.physics.parameters import (
    InjectorParameters,
    default_parameters,
    parameter_info,
    parameter_names,
)
from vinjector.physics.result import InjectorFault, InjectorState, ShotResult, ShotTrace
from vinjector.physics.shot import (
    ENERGIZING_TIME_RANGE_S,
    RAIL_PRESSURE_RANGE_PA,
    Injector,
    simulate_shot,
)

__all__ = [
    "ENERGIZING_TIME_RANGE_S",
    "RAIL_PRESSURE_RANGE_PA",
    "Injector",
    "InjectorFault",
    "InjectorParameters",
    "InjectorState",
    "ShotResult",
    "ShotTrace",
    "default_parameters",
    "parameter_info",
    "parameter_names",
    "simulate_shot",
]
