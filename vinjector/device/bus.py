"""Opening a python-can bus the way python-can's own tools do.

Defaults come from python-can's configuration (``can.rc``, ``CAN_INTERFACE`` /
``CAN_CHANNEL`` / ``CAN_CONFIG``, ``~/.canrc``...), so a user who set python-can up once
needs no flags; with nothing configured at all the bus is python-can's in-process
``virtual`` bus.
"""

from __future__ import annotations

from typing import Any

import can


def bus_config(interface: str | None = None, channel: Any = None, **kwargs: Any) -> dict:
    """The python-can bus configuration for these arguments (None = take the configured
    default); ``interface`` falls back to ``"virtual"`` when nothing is configured."""
    given = {k: v for k, v in dict(kwargs, interface=interface, channel=channel).items()
             if v is not None}
    try:
        config = dict(can.util.load_config(config=given))
    except can.CanInterfaceNotImplementedError:
        if interface is not None:
            known = ", ".join(sorted(can.VALID_INTERFACES))
            raise ValueError(f"CAN interface {interface!r} is not one of: {known}") from None
        config = dict(can.util.load_config(config=dict(given, interface="virtual")))
    if config.get("interface") == "virtual" and config.get("channel") is None:
        config["channel"] = "vinjector"
    return config


def open_bus(interface: str | None = None, channel: Any = None, **kwargs: Any) -> can.BusABC:
    """A python-can bus for ``bus_config(interface, channel, **kwargs)``; errors name the
    interface and channel."""
    config = bus_config(interface, channel, **kwargs)
    try:
        return can.Bus(**config)
    except (can.CanError, OSError, ImportError) as exc:
        raise OSError(f"cannot open CAN interface {config.get('interface')!r} channel "
                      f"{config.get('channel')!r}: {exc}") from exc


def supports_kernel_filters(bus: can.BusABC) -> bool:
    """Whether ``bus.set_filters`` filters in the kernel/hardware (socketcan and others
    that implement ``_apply_filters``) rather than in Python after reception."""
    return type(bus)._apply_filters is not can.BusABC._apply_filters
