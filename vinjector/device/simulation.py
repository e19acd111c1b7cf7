"""Where the device's shots are computed: in its own threads, or in child processes.

``ThreadBackend`` keeps the ``vinjector.Injector`` objects in the device process. The model
holds Python's GIL while it integrates, so a busy simulator thread starves the device's
receiver (and an in-process ECU) of the GIL. ``ProcessBackend`` runs the injectors of one
worker in a child process instead: the worker thread only waits on a pipe (without the
GIL), and several workers use several cores. Start-up costs one interpreter per worker
(about a second each, loading numba's cache).

Both offer ``fire(index, start_time_s, energizing_time_s, rail_pressure_pa, **kwargs)`` ->
``ShotResult``, ``reset(index)`` and ``close()``; errors from the model come back as
``ValueError`` with its message.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import threading
from typing import Any, Sequence

BACKENDS = ("thread", "process")


class ThreadBackend:
    """Injectors in this process."""

    def __init__(self, parameters: Sequence[Any], solver: str) -> None:
        from vinjector.physics import Injector

        self._injectors = [Injector(p, solver=solver) for p in parameters]

    def fire(self, index: int, start_time_s: float, energizing_time_s: float,
             rail_pressure_pa: float, **kwargs: Any):
        return self._injectors[index].fire(start_time_s, energizing_time_s, rail_pressure_pa,
                                           **kwargs)

    def reset(self, index: int) -> None:
        self._injectors[index].reset()

    def close(self) -> None:
        pass


def _child(conn, parameters, solver, trace_interval_s) -> None:  # pragma: no cover - child
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)     # the parent decides when to stop
    from vinjector.physics import Injector, simulate_shot

    injectors = {i: Injector(p, solver=solver) for i, p in parameters.items()}
    if injectors:
        first = next(iter(injectors.values()))
        simulate_shot(1e-3, 500e5, first.params, solver=solver)
        if trace_interval_s:
            simulate_shot(1e-3, 500e5, first.params, solver=solver,
                          sample_interval_s=trace_interval_s)
    conn.send(("ready", None))
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        if request is None:
            return
        kind, index, args, kwargs = request
        try:
            if kind == "reset":
                injectors[index].reset()
                conn.send(("ok", None))
            else:
                shot = injectors[index].fire(*args, **kwargs)
                # the restart points stay with the child's injector; the parent needs none
                conn.send(("ok", dataclasses.replace(shot, restart_points=None)))
        except ValueError as exc:
            conn.send(("ValueError", str(exc)))
        except Exception as exc:  # noqa: BLE001
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class ProcessBackend:
    """The injectors ``indices`` (0-based) in one child process; calls are synchronous and
    may come from one thread at a time (the worker that owns these injectors)."""

    def __init__(self, parameters: Sequence[Any], solver: str, indices: Sequence[int],
                 trace_interval_s: float | None = None, start_timeout_s: float = 120.0) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child_conn = ctx.Pipe()
        self._lock = threading.Lock()
        self.process = ctx.Process(
            target=_child, name="vinjector-sim",
            args=(child_conn, {i: parameters[i] for i in indices}, solver, trace_interval_s),
            daemon=True)
        self.process.start()
        child_conn.close()
        self._start_timeout_s = start_timeout_s

    def wait_ready(self) -> None:
        """Wait until the child has loaded the model (started in ``__init__``)."""
        if not self._conn.poll(self._start_timeout_s):
            self.process.kill()
            raise RuntimeError(f"simulation process did not start within "
                               f"{self._start_timeout_s:g} s")
        try:
            self._conn.recv()
        except EOFError:
            raise RuntimeError("simulation process ended while starting "
                               f"(exit code {self.process.exitcode})") from None

    def _call(self, kind: str, index: int, args=(), kwargs=None):
        with self._lock:
            self._conn.send((kind, index, args, kwargs or {}))
            status, value = self._conn.recv()
        if status == "ok":
            return value
        if status == "ValueError":
            raise ValueError(value)
        raise RuntimeError(f"simulation process: {value}")

    def fire(self, index: int, start_time_s: float, energizing_time_s: float,
             rail_pressure_pa: float, **kwargs: Any):
        return self._call("fire", index, (start_time_s, energizing_time_s, rail_pressure_pa),
                          kwargs)

    def reset(self, index: int) -> None:
        self._call("reset", index)

    def close(self) -> None:
        try:
            with self._lock:
                self._conn.send(None)
        except (OSError, ValueError):
            pass
        self.process.join(5.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(1.0)
        self._conn.close()


class RoutedBackends:
    """One backend per worker; injector ``index`` is served by backend ``index % n``."""

    def __init__(self, backends: Sequence[Any]) -> None:
        self.backends = list(backends)

    def for_worker(self, w: int):
        return self.backends[w]

    def close(self) -> None:
        for b in self.backends:
            b.close()


def make_backends(kind: str, parameters: Sequence[Any], solver: str, workers: int,
                  trace_interval_s: float | None) -> RoutedBackends:
    if kind not in BACKENDS:
        raise ValueError(f"simulation = {kind!r} is not one of: {', '.join(BACKENDS)}")
    if kind == "thread":
        shared = ThreadBackend(parameters, solver)
        return RoutedBackends([shared] * workers)
    backends = [ProcessBackend(parameters, solver,
                               [i for i in range(len(parameters)) if i % workers == w],
                               trace_interval_s) for w in range(workers)]
    try:
        for b in backends:
            b.wait_ready()
    except BaseException:
        for b in backends:
            b.close()
        raise
    return RoutedBackends(backends)
