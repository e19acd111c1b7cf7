"""Test helpers: ``EcuClient`` (the ECU's side of the wire) and the pytest plugin."""

from vinjector.testing.ecu import (
    DeviceStatusReport,
    EcuClient,
    InjectionResult,
    PendingCommand,
)

__all__ = ["DeviceStatusReport", "EcuClient", "InjectionResult", "PendingCommand"]
