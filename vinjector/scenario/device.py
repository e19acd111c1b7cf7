"""Starting the in-process device a scenario's ``[device]`` table describes."""

from __future__ import annotations

from typing import Any

from vinjector.scenario.model import DeviceSpec


def device_kwargs(spec: DeviceSpec) -> dict[str, Any]:
    """Keyword arguments of ``vinjector.device.Device`` for ``spec`` (only those given, so
    the device's own defaults apply to the rest)."""
    kwargs: dict[str, Any] = {"injectors": spec.injectors}
    if spec.injector is not None:
        kwargs["injector"] = spec.injector
    if spec.timing is not None:
        kwargs["timing"] = spec.timing
    if spec.params is not None:
        kwargs["params"] = str(spec.params)
    if spec.tolerance is not None:
        kwargs["tolerance"] = spec.tolerance
    if spec.seed is not None:
        kwargs["seed"] = spec.seed
    if spec.service_time_s is not None:
        kwargs["service_time_s"] = spec.service_time_s
    if spec.shot_memo is not None:
        kwargs["shot_memo"] = spec.shot_memo
    return kwargs


def start_device(spec: DeviceSpec, interface: str | None, channel: Any, recorder=None,
                 dbc: Any = None, clock: Any = None):
    """A started ``Device`` on ``interface``/``channel`` (on ``clock``: None is the wall
    clock, or a ``VirtualClock``), with the DBC at ``dbc`` (None: the packaged one);
    ``stop()`` it when done."""
    from vinjector.device.device import Device

    device = Device(interface=interface, channel=channel, recorder=recorder, dbc=dbc,
                    clock=clock, **device_kwargs(spec))
    device.start()
    return device
