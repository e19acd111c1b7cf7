"""The virtual injector device: ``Device`` on a python-can bus (see ``docs/device.md``).

The device's public contract is what this package exports (and ``vinjector.device.recorder``,
the interface the device reports to a log through); the other modules are its internals.
Names load on first use, so that a log writer importing ``Recorder`` does not pay for the
device's imports (python-can, cantools).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "DEVICE_DEFAULT_INJECTOR": "vinjector.device.injectors",
    "SCATTER_PARAMETERS": "vinjector.device.injectors",
    "TIMINGS": "vinjector.device.device",
    "Device": "vinjector.device.device",
    "DeviceStats": "vinjector.device.answers",
    "EngineState": "vinjector.device.inputs",
    "Recorder": "vinjector.device.recorder",
    "bus_config": "vinjector.bus",
    "injector_fault": "vinjector.device.injectors",
    "injector_parameters": "vinjector.device.injectors",
    "open_bus": "vinjector.bus",
    "supports_kernel_filters": "vinjector.bus",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'vinjector.device' has no attribute {name!r}")
