"""Stand-ins for the physics' ShotResult in recorder-only tests.

Their numbers are arbitrary test data for the log format (never presented as physics);
tests that need real shots call ``vinjector.simulate_shot``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vinjector.log.schema import TRACE_SIGNALS


@dataclass
class FakeTrace:
    time_s: np.ndarray
    voltage_v: np.ndarray
    current_a: np.ndarray
    armature_lift_m: np.ndarray
    chamber_pressure_pa: np.ndarray
    needle_lift_m: np.ndarray
    injection_rate_kg_per_s: np.ndarray
    quantity_kg: np.ndarray


def fake_trace(n: int = 200, seed: int = 0) -> FakeTrace:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 10e-6
    return FakeTrace(t, *(rng.random(n) for _ in TRACE_SIGNALS[1:]))


@dataclass
class FakeParams:
    values: dict[str, Any] = field(default_factory=lambda: {"a": 1.5, "b": 2.0})

    def to_dict(self) -> dict[str, Any]:
        return dict(self.values)


@dataclass
class FakeResult:
    quantity_mg: float = 12.5
    hydraulic_delay_s: float | None = 3e-4
    injection_duration_s: float | None = 1.1e-3
    injected: bool = True
    inputs: dict[str, Any] = field(
        default_factory=lambda: {"energizing_time_s": 1e-3, "rail_pressure_pa": 800e5}
    )
    trace: FakeTrace | None = None
    # A result that carries its parameter set (``params``, the one name the sink looks
    # for) gets it written on ``/injector/N/parameters``; the device's ``ShotResult``
    # carries none (the device writes its parameters as metadata when it starts).
    params: FakeParams | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "quantity_mg": self.quantity_mg,
            "hydraulic_delay_s": self.hydraulic_delay_s,
            "injection_duration_s": self.injection_duration_s,
            "injected": self.injected,
        }
