"""vinjector's pytest plugin (registered through the ``pytest11`` entry point).

Fixtures:

- ``vinjector_device``: a started ``vinjector.device.Device``; by default on python-can's
  in-process ``virtual`` bus on a channel of its own (one per test), timing ``immediate``,
  the ``passenger-car`` injector preset (the device's default). Configure it per test with
  the marker ``@pytest.mark.vinjector(injector="heavy-duty", injectors=6,
  timing="realtime", tolerance=0.02, ...)`` (any ``Device`` keyword) or by overriding the
  fixture ``vinjector_device_options`` (a dict of ``Device`` keywords); the marker wins.
- ``ecu``: a started ``vinjector.testing.EcuClient`` on the same bus as the device.
- ``vinjector_bus_config``: the ``interface``/``channel``/``bus_kwargs`` both use.
- ``vinjector_clock``: ``"virtual"`` or ``"wall"``, the clock both run on. On the default
  in-process bus it is **virtual time** (``vinjector.clock``): the same results, latencies
  and OVERLOAD answers on every run whatever the CI machine is doing, and faster than real
  time; waits advance it (``ecu.await_result``, ``ecu.await_status``, ``ecu.sleep(s)``;
  ``time.sleep`` does not), and everything runs on the test's thread. On any other bus it
  is the wall clock. Choose per test with ``@pytest.mark.vinjector(clock="wall")``, for
  the run with ``--vinjector-clock wall|virtual``.

Options: ``--vinjector-injector NAME`` sets the injector preset of every test's device
(a marker's or ``vinjector_device_options``' ``injector`` still wins); ``--vinjector-interface`` / ``--vinjector-channel`` put device and ECU on a real
bus (``socketcan`` / ``vcan0``; the wall clock: virtual time there is a usage error);
``--vinjector-external`` starts no device (one is already on that bus: ``vinjector_device``
is then None; the wall clock).
"""

from __future__ import annotations

import uuid
from typing import Any

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("vinjector", "vinjector virtual injector")
    group.addoption("--vinjector-interface", default=None,
                    help="python-can interface for the vinjector fixtures (default: virtual, "
                         "in-process)")
    group.addoption("--vinjector-channel", default=None,
                    help="python-can channel for the vinjector fixtures (e.g. vcan0)")
    group.addoption("--vinjector-injector", default=None, metavar="NAME",
                    help="injector preset of the vinjector_device fixture (default: "
                         "passenger-car; `vinjector injectors` lists them)")
    group.addoption("--vinjector-clock", default=None, choices=("virtual", "wall"),
                    help="clock of the vinjector fixtures (default: virtual time on the "
                         "in-process bus, the wall clock on any other)")
    group.addoption("--vinjector-external", action="store_true", default=False,
                    help="do not start a device: talk to one already on the bus")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "vinjector(**options): keyword arguments for the vinjector_device fixture's "
        "Device (injector, injectors, timing, tolerance, seed, params, queue_limit, ...)")
    clock = config.getoption("--vinjector-clock", default=None)
    interface = config.getoption("--vinjector-interface", default=None)
    if clock == "virtual" and (config.getoption("--vinjector-external", default=False)
                               or interface not in (None, "virtual")):
        raise pytest.UsageError(
            "--vinjector-clock virtual works only with the in-process device on the "
            f"in-process bus; {'an external device' if interface in (None, 'virtual') else 'interface ' + repr(interface)}"
            " runs on the wall clock")
    injector = config.getoption("--vinjector-injector", default=None)
    if injector is not None:
        from vinjector.physics.presets import preset_names

        if injector not in preset_names():
            raise pytest.UsageError(
                f"--vinjector-injector {injector}: unknown injector preset; the presets "
                f"are: {', '.join(preset_names())}")


@pytest.fixture
def vinjector_bus_config(request: pytest.FixtureRequest) -> dict[str, Any]:
    """``interface``, ``channel`` and ``bus_kwargs`` for the device and the ECU."""
    interface = request.config.getoption("--vinjector-interface")
    channel = request.config.getoption("--vinjector-channel")
    if interface is None and channel is None:
        # A channel per test: tests (and xdist workers) do not hear each other.
        return {"interface": "virtual", "channel": f"vinjector-{uuid.uuid4().hex[:12]}",
                "bus_kwargs": {}}
    return {"interface": interface, "channel": channel, "bus_kwargs": {}}


@pytest.fixture
def vinjector_clock(request: pytest.FixtureRequest, vinjector_bus_config: dict[str, Any]) -> str:
    """``"virtual"`` or ``"wall"``: the marker's ``clock``, else ``--vinjector-clock``, else
    virtual time on the in-process bus and the wall clock on any other."""
    marker = request.node.get_closest_marker("vinjector")
    clock = marker.kwargs.get("clock") if marker is not None else None
    if clock is None:
        clock = request.config.getoption("--vinjector-clock")
    in_process = (vinjector_bus_config.get("interface") in (None, "virtual")
                  and not request.config.getoption("--vinjector-external"))
    if clock is None:
        return "virtual" if in_process else "wall"
    if clock not in ("virtual", "wall"):
        pytest.fail(f"vinjector marker: clock = {clock!r} is not one of: virtual, wall",
                    pytrace=False)
    if clock == "virtual" and not in_process:
        pytest.fail("vinjector: clock = 'virtual' works only with the in-process device on "
                    "the in-process bus", pytrace=False)
    return clock


@pytest.fixture
def vinjector_device_options() -> dict[str, Any]:
    """Override to set ``Device`` keywords for every test of a module or directory."""
    return {"timing": "immediate"}


@pytest.fixture
def vinjector_device(request: pytest.FixtureRequest, vinjector_bus_config: dict[str, Any],
                     vinjector_device_options: dict[str, Any], vinjector_clock: str):
    """A running ``Device`` (None with ``--vinjector-external``)."""
    if request.config.getoption("--vinjector-external"):
        yield None
        return
    from vinjector.device import Device

    options: dict[str, Any] = {"clock": vinjector_clock}
    injector = request.config.getoption("--vinjector-injector")
    if injector is not None:
        options["injector"] = injector
    options.update(vinjector_device_options)
    marker = request.node.get_closest_marker("vinjector")
    if marker is not None:
        options.update(marker.kwargs)
    options["clock"] = vinjector_clock
    device = Device(**vinjector_bus_config, **options)
    device.start()
    try:
        yield device
    finally:
        device.stop()


@pytest.fixture
def ecu(vinjector_device, vinjector_bus_config: dict[str, Any], vinjector_clock: str):
    """An ``EcuClient`` on the device's bus and clock (started; closed after the test)."""
    from vinjector.testing.ecu import EcuClient

    dbc = getattr(vinjector_device, "dbc_path", None)
    clock = vinjector_device.clock if vinjector_device is not None else vinjector_clock
    client = EcuClient(**vinjector_bus_config, dbc=dbc, clock=clock)
    client.start()
    try:
        yield client
    finally:
        client.close()
