"""Fixtures of the vcan lane: the plugin's ``vinjector_device`` and ``ecu`` on SocketCAN.

``vinjector_bus_config`` is overridden so that the pytest plugin's fixtures put the device
and the ECU helper on python-can's ``socketcan`` interface, channel ``vcan0`` (see
``vcan_support.CHANNEL``), instead of a private in-process virtual bus.
"""

from __future__ import annotations

from typing import Any

import pytest

from .vcan_support import CHANNEL, LANE_DEVICE_OPTIONS


@pytest.fixture
def vinjector_bus_config() -> dict[str, Any]:
    return {"interface": "socketcan", "channel": CHANNEL, "bus_kwargs": {}}


@pytest.fixture
def vinjector_device_options() -> dict[str, Any]:
    return dict(LANE_DEVICE_OPTIONS)
