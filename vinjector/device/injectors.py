"""Per-cylinder parameter sets (with a seeded tolerance scatter) and the fault mapping."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from vinjector.wire import FaultType

if TYPE_CHECKING:  # pragma: no cover
    from vinjector.physics import InjectorFault, InjectorParameters

MAX_INJECTORS = 8

# The parameters a production tolerance scatters: the ones set by machining and assembly
# (orifices, holes, springs) and by the winding (resistance, force constant).
SCATTER_PARAMETERS = (
    "nozzle_hole_diameter_m",
    "inlet_orifice_diameter_m",
    "outlet_orifice_diameter_m",
    "armature_spring_preload_n",
    "needle_spring_preload_n",
    "coil_resistance_20c_ohm",
    "force_constant_n_per_a",
)


def base_parameters(params: Any = None) -> "InjectorParameters":
    """``params`` as an ``InjectorParameters``: None = the calibrated default, a path = a
    TOML file (``[parameters]`` over the default), or an ``InjectorParameters``."""
    from vinjector.physics import InjectorParameters, default_parameters

    if params is None:
        return default_parameters()
    if isinstance(params, InjectorParameters):
        return params
    if isinstance(params, (str, os.PathLike)):
        return InjectorParameters.from_toml(params, base=default_parameters())
    raise ValueError(f"params = {params!r} is not None, a TOML path or an InjectorParameters")


def scattered(base: "InjectorParameters", cylinder: int, tolerance: float,
              seed: int) -> "InjectorParameters":
    """``base`` with each of ``SCATTER_PARAMETERS`` multiplied by a factor drawn uniformly
    from ``[1 - tolerance, 1 + tolerance]``; the draw depends only on ``(seed, cylinder)``,
    so the same seed gives the same injectors."""
    if tolerance == 0:
        return base
    rng = np.random.default_rng([int(seed), int(cylinder)])
    changes = {name: getattr(base, name) * (1.0 + tolerance * rng.uniform(-1.0, 1.0))
               for name in SCATTER_PARAMETERS}
    params = base.replace(**changes)
    params.validate()
    return params


def injector_parameters(count: int, params: Any = None, tolerance: float = 0.0,
                        seed: int = 0) -> list["InjectorParameters"]:
    """The parameter sets of injectors 1..count. ``params`` may also be a sequence of
    ``count`` entries (one per injector, each as ``base_parameters`` takes)."""
    if not 1 <= int(count) <= MAX_INJECTORS:
        raise ValueError(f"injectors = {count} is outside the allowed range 1..{MAX_INJECTORS}")
    if not 0.0 <= float(tolerance) <= 0.2:
        raise ValueError(f"tolerance = {tolerance:g} is outside the allowed range 0..0.2 "
                         "(0..20 %)")
    if isinstance(params, Sequence) and not isinstance(params, (str, bytes)):
        if len(params) != count:
            raise ValueError(f"{len(params)} parameter sets given for {count} injectors")
        bases = [base_parameters(p) for p in params]
    else:
        bases = [base_parameters(params)] * count
    return [scattered(b, i + 1, tolerance, seed) for i, b in enumerate(bases)]


# FaultType -> the InjectorFault fields it sets.
_FAULT_FIELDS = {
    FaultType.NONE: {},
    FaultType.COIL_OPEN: {"coil_open": True},
    FaultType.COIL_SHORT: {"coil_short": True},
    FaultType.NEEDLE_STUCK_CLOSED: {"needle_stuck": "closed"},
    FaultType.NEEDLE_STUCK_OPEN: {"needle_stuck": "open"},
    FaultType.NOZZLE_COKING: {},
}

# Faults that make the result status INJECTOR_FAULT (coking and a coil temperature override
# only change the shot; an ECU must find those from the quantity).
REPORTED_FAULTS = (FaultType.COIL_OPEN, FaultType.COIL_SHORT, FaultType.NEEDLE_STUCK_CLOSED,
                   FaultType.NEEDLE_STUCK_OPEN)


def injector_fault(fault_type: FaultType | str | int, flow_loss_pct: float = 0.0,
                   coil_temperature_c: float | None = None) -> "InjectorFault | None":
    """The ``vinjector.InjectorFault`` for a ``TEST_FaultControl`` setting (None = no
    fault). ``flow_loss_pct`` counts only with ``NOZZLE_COKING``."""
    from vinjector.physics import InjectorFault

    kind = FaultType[fault_type] if isinstance(fault_type, str) else FaultType(fault_type)
    fields = dict(_FAULT_FIELDS[kind])
    if kind == FaultType.NOZZLE_COKING:
        fields["nozzle_flow_loss_pct"] = float(flow_loss_pct)
    if coil_temperature_c is not None:
        fields["coil_temperature_c"] = float(coil_temperature_c)
    fault = InjectorFault(**fields)
    return fault if fault.any else None


def fault_is_reported(fault: "InjectorFault | None") -> bool:
    """Whether a shot under ``fault`` is answered INJECTOR_FAULT rather than OK."""
    return fault is not None and bool(fault.coil_open or fault.coil_short
                                      or fault.needle_stuck is not None)
