"""vinjector: a virtual common-rail diesel injector on CAN for testing ECU software.

``simulate_shot`` is the one door into the physics; see ``docs/architecture.md``.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "simulate_shot",
    "Injector",
    "InjectorParameters",
    "InjectorFault",
    "InjectorState",
    "ShotResult",
    "ShotTrace",
    "default_parameters",
]

_PHYSICS = set(__all__) - {"__version__"}


def __getattr__(name: str):
    # Lazy: importing vinjector (for the CLI's --help, the pytest plugin) must not pay for
    # numba's start-up.
    if name in _PHYSICS:
        from vinjector import physics

        return getattr(physics, name)
    raise AttributeError(f"module 'vinjector' has no attribute {name!r}")
