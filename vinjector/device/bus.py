"""Moved to ``vinjector.bus`` (the bus is a layer below the device, shared with the ECU side).

This name stays importable, as the same module object: patching ``vinjector.device.bus``
patches ``vinjector.bus``.
"""

import sys

from vinjector import bus as _bus

sys.modules[__name__] = _bus
