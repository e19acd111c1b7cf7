"""The wire contract: the DBC (``dbc/vinjector.dbc``), E2E protection and the codec.

``load_database()`` gives the cantools database of the contract; ``Codec`` encodes and
decodes its messages with the E2E counter/CRC filled in and checked and with range checks
that cantools does not do. Message names are module constants (``INJECTION_CMD``...); the
choice lists are enums (``Status``, ``PulseType``, ``FaultType``, ``DeviceState``,
``TimingMode``) that tests keep equal to the DBC's.
"""

from __future__ import annotations

from vinjector.wire.codec import (
    DEVICE_RX_MESSAGES,
    DEVICE_TX_MESSAGES,
    ENGINE_STATE,
    FAULT_CONTROL,
    INJECTION_CMD,
    MESSAGE_NAMES,
    OPTIONAL_MESSAGES,
    REQUIRED_SIGNALS,
    RESULT,
    RESULT2,
    STATUS,
    STATUS2,
    STATUS3,
    Codec,
    DeviceState,
    FaultType,
    FrameError,
    PulseType,
    SignalError,
    Status,
    TimingMode,
    WireError,
    dbc_path_of,
    default_dbc_path,
    load_database,
)
from vinjector.wire.e2e import (
    COUNTER_MAX,
    CRC_TABLE,
    AliveCounter,
    CounterChecker,
    CounterStatus,
    crc8_sae_j1850,
    crc_start,
    e2e_crc,
    next_counter,
    previous_counter,
)

__all__ = [
    "COUNTER_MAX",
    "CRC_TABLE",
    "DEVICE_RX_MESSAGES",
    "DEVICE_TX_MESSAGES",
    "ENGINE_STATE",
    "FAULT_CONTROL",
    "INJECTION_CMD",
    "MESSAGE_NAMES",
    "OPTIONAL_MESSAGES",
    "REQUIRED_SIGNALS",
    "RESULT",
    "RESULT2",
    "STATUS",
    "STATUS2",
    "STATUS3",
    "AliveCounter",
    "Codec",
    "CounterChecker",
    "CounterStatus",
    "DeviceState",
    "FaultType",
    "FrameError",
    "PulseType",
    "SignalError",
    "Status",
    "TimingMode",
    "WireError",
    "crc8_sae_j1850",
    "crc_start",
    "e2e_crc",
    "dbc_path_of",
    "default_dbc_path",
    "load_database",
    "next_counter",
    "previous_counter",
]
