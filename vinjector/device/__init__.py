"""The virtual injector device: ``Device`` on a python-can bus (see ``docs/device.md``)."""

from vinjector.device.bus import bus_config, open_bus, supports_kernel_filters
from vinjector.device.device import TIMINGS, Device, DeviceStats, EngineState
from vinjector.device.injectors import (
    DEVICE_DEFAULT_INJECTOR,
    SCATTER_PARAMETERS,
    injector_fault,
    injector_parameters,
)

__all__ = [
    "DEVICE_DEFAULT_INJECTOR",
    "SCATTER_PARAMETERS",
    "TIMINGS",
    "Device",
    "DeviceStats",
    "EngineState",
    "bus_config",
    "injector_fault",
    "injector_parameters",
    "open_bus",
    "supports_kernel_filters",
]
