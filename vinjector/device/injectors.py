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


# The device's injector when none is named: an ECU tester sends pilots of 0.5-3 mg and mains
# of 5-80 mg at 250-2000 bar, which only the modern presets answer physically (the paper's
# bench injector opens only from 555 us and has no pilot region). The physics API
# (``simulate_shot``, ``default_parameters()``) stays on ``paper``, the validated set.
DEVICE_DEFAULT_INJECTOR = "passenger-car"


def injector_name(injector: str | None = None) -> str:
    """The preset name the device uses for ``injector`` (None = ``DEVICE_DEFAULT_INJECTOR``);
    an unknown name raises ``ValueError`` naming the presets."""
    from vinjector.physics.presets import check_preset_name

    return check_preset_name(DEVICE_DEFAULT_INJECTOR if injector is None else injector)


def base_parameters(params: Any = None, injector: str | None = None) -> "InjectorParameters":
    """``params`` as an ``InjectorParameters``: None = the preset ``injector`` (None =
    ``DEVICE_DEFAULT_INJECTOR``), a path = a TOML file (``[parameters]`` over that preset,
    or over its own ``preset = "NAME"``), or an ``InjectorParameters`` (used as it is)."""
    from vinjector.physics import InjectorParameters
    from vinjector.physics.parameters import load_parameters

    if isinstance(params, InjectorParameters):
        return params
    if params is not None and not isinstance(params, (str, os.PathLike)):
        raise ValueError(f"params = {params!r} is not None, a TOML path or an "
                         "InjectorParameters")
    return load_parameters(params, None if injector is None else injector_name(injector),
                           default=DEVICE_DEFAULT_INJECTOR)


def parameter_origin(params: Any = None, injector: str | None = None) -> dict[str, str]:
    """Where a base parameter set comes from, for the log's metadata: ``preset`` (the preset
    the set starts from; for an ``InjectorParameters`` the preset it equals, else "") and
    ``params_file`` (the TOML read over it, else "")."""
    from vinjector.physics import InjectorParameters
    from vinjector.physics.parameters import preset_parameters, read_parameter_file
    from vinjector.physics.presets import preset_names

    if isinstance(params, InjectorParameters):
        same = [n for n in preset_names() if preset_parameters(n) == params]
        return {"preset": same[0] if same else "", "params_file": ""}
    name = injector_name(injector)
    if params is None:
        return {"preset": name, "params_file": ""}
    path = os.fspath(params)
    return {"preset": read_parameter_file(path).preset or name, "params_file": path}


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
                        seed: int = 0, injector: str | None = None
                        ) -> list["InjectorParameters"]:
    """The parameter sets of injectors 1..count, from the preset ``injector`` (None =
    ``DEVICE_DEFAULT_INJECTOR``) and ``params`` as ``base_parameters`` takes them.
    ``params`` may also be a sequence of ``count`` entries (one per injector)."""
    return [scattered(b, i + 1, tolerance, seed)
            for i, b in enumerate(_bases(count, params, tolerance, injector))]


def injector_origins(count: int, params: Any = None,
                     injector: str | None = None) -> list[dict[str, str]]:
    """``parameter_origin`` of each of injectors 1..count (as ``injector_parameters``)."""
    return [parameter_origin(p, injector) for p in _per_injector(count, params)]


def _per_injector(count: int, params: Any) -> list[Any]:
    if isinstance(params, Sequence) and not isinstance(params, (str, bytes)):
        if len(params) != count:
            raise ValueError(f"{len(params)} parameter sets given for {count} injectors")
        return list(params)
    return [params] * count


def _bases(count: int, params: Any, tolerance: float,
           injector: str | None) -> list["InjectorParameters"]:
    if not 1 <= int(count) <= MAX_INJECTORS:
        raise ValueError(f"injectors = {count} is outside the allowed range 1..{MAX_INJECTORS}")
    if not 0.0 <= float(tolerance) <= 0.2:
        raise ValueError(f"tolerance = {tolerance:g} is outside the allowed range 0..0.2 "
                         "(0..20 %)")
    entries = _per_injector(count, params)
    if all(p is entries[0] for p in entries):
        return [base_parameters(entries[0], injector)] * count   # one file read, not count
    return [base_parameters(p, injector) for p in entries]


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
