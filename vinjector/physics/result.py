"""The one result type of a shot, its trace, the injector's state and its faults."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vinjector.physics import model


@dataclass(frozen=True)
class InjectorState:
    """Where an injector's moving parts are: the state vector and the modes (``model``).

    ``InjectorState.at_rest(rail_pressure_pa)`` is a closed injector with the working
    chamber at rail pressure and no current.
    """

    current_a: float
    armature_lift_m: float
    armature_velocity_m_per_s: float
    chamber_pressure_pa: float
    needle_lift_m: float
    needle_velocity_m_per_s: float
    armature_mode: int = model.SEAT
    needle_mode: int = model.SEAT
    chamber_settled: bool = True

    @classmethod
    def at_rest(cls, rail_pressure_pa: float) -> "InjectorState":
        return cls(0.0, 0.0, 0.0, float(rail_pressure_pa), 0.0, 0.0)

    @classmethod
    def from_arrays(cls, s: np.ndarray, modes: np.ndarray) -> "InjectorState":
        return cls(float(s[0]), float(s[1]), float(s[2]), float(s[3]), float(s[4]),
                   float(s[5]), int(modes[model.M_ARM]), int(modes[model.M_NEEDLE]),
                   bool(modes[model.M_SETTLED]))

    def state_vector(self) -> np.ndarray:
        return np.array([self.current_a, self.armature_lift_m, self.armature_velocity_m_per_s,
                         self.chamber_pressure_pa, self.needle_lift_m,
                         self.needle_velocity_m_per_s, 0.0])

    @property
    def closed(self) -> bool:
        return (self.armature_mode == model.SEAT and self.needle_mode == model.SEAT)

    def to_dict(self) -> dict[str, Any]:
        return {
            "current_a": self.current_a,
            "armature_lift_m": self.armature_lift_m,
            "armature_velocity_m_per_s": self.armature_velocity_m_per_s,
            "chamber_pressure_pa": self.chamber_pressure_pa,
            "needle_lift_m": self.needle_lift_m,
            "needle_velocity_m_per_s": self.needle_velocity_m_per_s,
            "armature_mode": self.armature_mode,
            "needle_mode": self.needle_mode,
            "chamber_settled": self.chamber_settled,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "InjectorState":
        return cls(**d)


NEEDLE_STUCK = (None, "closed", "open")


@dataclass(frozen=True)
class InjectorFault:
    """Faults an ECU's diagnostics must see (set through ``TEST_FaultControl``).

    - ``coil_open``: the winding is broken: no current, no force;
    - ``coil_short``: the winding is bypassed: current limited by the series resistance only,
      no magnetic force;
    - ``needle_stuck``: ``"closed"`` (never lifts) or ``"open"`` (held at full lift: the
      nozzle flows for the whole simulated window);
    - ``nozzle_flow_loss_pct``: coked spray holes, their flow area reduced by this percentage;
    - ``coil_temperature_c``: overrides the coil temperature (resistance).
    """

    coil_open: bool = False
    coil_short: bool = False
    needle_stuck: str | None = None
    nozzle_flow_loss_pct: float = 0.0
    coil_temperature_c: float | None = None

    def __post_init__(self) -> None:
        if self.needle_stuck not in NEEDLE_STUCK:
            raise ValueError(f"needle_stuck = {self.needle_stuck!r} is not one of "
                             "None, 'closed', 'open'")
        loss = self.nozzle_flow_loss_pct
        if not (isinstance(loss, (int, float)) and 0.0 <= loss <= 100.0):
            raise ValueError(f"nozzle_flow_loss_pct = {loss!r} is outside [0, 100]")
        temp = self.coil_temperature_c
        if temp is not None and not (isinstance(temp, (int, float)) and -40 <= temp <= 200):
            raise ValueError(f"coil_temperature_c = {temp!r} is outside [-40, 200]")

    @property
    def any(self) -> bool:
        return self != InjectorFault()

    def to_dict(self) -> dict[str, Any]:
        return {"coil_open": self.coil_open, "coil_short": self.coil_short,
                "needle_stuck": self.needle_stuck,
                "nozzle_flow_loss_pct": self.nozzle_flow_loss_pct,
                "coil_temperature_c": self.coil_temperature_c}

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> "InjectorFault | None":
        return None if d is None else cls(**d)


@dataclass(frozen=True)
class ShotTrace:
    """Sampled signals of one shot (the paper's Figs. 3-8), SI units, time from the start
    of energizing."""

    time_s: np.ndarray
    voltage_v: np.ndarray
    current_a: np.ndarray
    armature_lift_m: np.ndarray
    chamber_pressure_pa: np.ndarray
    needle_lift_m: np.ndarray
    injection_rate_kg_per_s: np.ndarray
    quantity_kg: np.ndarray

    @classmethod
    def from_array(cls, array: np.ndarray) -> "ShotTrace":
        return cls(*(np.ascontiguousarray(array[:, k]) for k in range(len(TRACE_COLUMNS))))

    def columns(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in TRACE_COLUMNS}

    def __len__(self) -> int:
        return len(self.time_s)


#: The columns of a sampled trace, in the order the solvers write them: ShotTrace's fields,
#: the one place they are defined (the solvers' arrays, the log's trace records).
TRACE_COLUMNS = tuple(f.name for f in dataclasses.fields(ShotTrace))


def _none_if_nan(x: float) -> float | None:
    return None if x is None or math.isnan(x) else float(x)


class InjectionTimes:
    """What follows from a shot's ``start_of_injection_s`` / ``end_of_injection_s`` (``None``
    when the needle never opened), for ``ShotResult`` and the device's slim shot alike."""

    __slots__ = ()
    start_of_injection_s: float | None
    end_of_injection_s: float | None

    @property
    def injected(self) -> bool:
        return self.start_of_injection_s is not None

    @property
    def hydraulic_delay_s(self) -> float | None:
        """Start of energizing to needle opening."""
        return self.start_of_injection_s

    @property
    def injection_duration_s(self) -> float | None:
        if self.start_of_injection_s is None or self.end_of_injection_s is None:
            return None
        return self.end_of_injection_s - self.start_of_injection_s


@dataclass(frozen=True)
class ShotResult(InjectionTimes):
    """What one shot delivered. Times are from the start of energizing."""

    quantity_mg: float
    start_of_injection_s: float | None
    end_of_injection_s: float | None
    peak_rate_mg_per_ms: float
    end_time_s: float
    at_rest: bool
    final_state: InjectorState
    inputs: dict[str, Any]
    solver: str
    trace: ShotTrace | None = field(default=None, repr=False)
    steps: int = 0
    # Rows of (t, state, modes) from which this shot can be continued (``simulate_shot(...,
    # restart_points=True)``, fast solver); not part of the result's summary.
    restart_points: np.ndarray | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (no trace)."""
        return {
            "quantity_mg": self.quantity_mg,
            "hydraulic_delay_s": self.hydraulic_delay_s,
            "injection_duration_s": self.injection_duration_s,
            "start_of_injection_s": self.start_of_injection_s,
            "end_of_injection_s": self.end_of_injection_s,
            "peak_rate_mg_per_ms": self.peak_rate_mg_per_ms,
            "end_time_s": self.end_time_s,
            "at_rest": self.at_rest,
            "injected": self.injected,
            "solver": self.solver,
            "inputs": self.inputs,
            "final_state": self.final_state.to_dict(),
        }
