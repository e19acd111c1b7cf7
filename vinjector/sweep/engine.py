"""The engine: batches of shots on a Dask cluster, results streamed to a sink as they finish.

A batch is one rail pressure, a range of parameter sets (injectors, or rows of the Sobol
sample) and a range of the operating points' pulse programs. Each parameter set is drawn
from its own child of ``numpy.random.SeedSequence(seed)`` (Sobol: its own row of the Saltelli
sample), and each shot starts from rest, so a shot's result depends only on the study and its
(parameter set, operating point): not on how the work is split, on which worker it runs, or
whether a lost worker's batch ran twice. The client writes each finished batch once
(``as_completed`` yields every future once, Dask re-runs a lost one).

With no cluster given, a ``LocalCluster`` of worker processes (one thread each, the
numba solver holds the GIL) starts on this machine's cores and stops with the study, with
Dask's housekeeping slowed down (``LOCAL_CLUSTER_CONFIG``): it shares the cores with the
workers.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import uuid
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Protocol

import numpy as np

from vinjector.errors import UsageError
from vinjector.sweep.study import Program, Scatter, Study

# The largest task: ~100-120 us per shot, 10,000 shots are ~1 s of work against a few ms
# of scheduling and one Parquet file per rail pressure written by the client (~1-3 ms each).
DEFAULT_BATCH_SHOTS = 10_000
# The smallest task, at the end of a study (the tasks shrink as the work left does).
MIN_BATCH_SHOTS = 200
# Guided self-scheduling: each task takes 1/(GUIDED_FACTOR * workers) of the parameter sets
# still to be handed out (within the two bounds), so the last tasks are small and the
# workers finish together whatever their speed.
GUIDED_FACTOR = 2
SCHEDULER_TIMEOUT_S = 10

# The local cluster's housekeeping, which runs in the client's process (scheduler, nannies)
# and in every worker, on the cores the shots need. Dask's defaults (event-loop health tick
# every 20 ms, system monitor with disk counters every 500 ms, the nannies' memory check every
# 100 ms) cost ~0.14 core with 2 idle workers on the 2-core development machine; these
# ~0.03. None of it is used here: no dashboard, and the workers' results are small.
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,      # the statistical profiler: ~1 %/shot
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.admin.system-monitor.disk": False,
    "distributed.worker.memory.monitor-interval": "1s",
}


@dataclass(frozen=True)
class Plan:
    """What a worker needs to run any batch of a study (small, picklable)."""

    base: Any                             # InjectorParameters
    scatter: tuple[Scatter, ...]
    rails_pa: tuple[float, ...]
    programs: tuple[Program, ...]
    seed: int
    method: str
    kind: str

    @classmethod
    def of(cls, study: Study) -> "Plan":
        return cls(study.base, study.scatter, study.rails_pa, study.programs, study.seed,
                   study.method, study.kind)


@dataclass(frozen=True)
class Batch:
    rail_index: int
    set_start: int
    set_stop: int
    program_start: int
    program_stop: int

    @property
    def key(self) -> str:
        return (f"{self.rail_index}-{self.set_start}-{self.set_stop}-{self.program_start}-"
                f"{self.program_stop}")


def injector_seed(seed: int, index: int) -> np.random.SeedSequence:
    """The ``index``-th child of ``SeedSequence(seed).spawn(n)``, made directly (a spawned
    child is ``SeedSequence(seed, spawn_key=(index,))``), so a worker need not spawn all n."""
    return np.random.SeedSequence(seed, spawn_key=(int(index),))


def unit_draws(seed: int, start: int, stop: int, dims: int) -> np.ndarray:
    """Monte Carlo: each parameter set's point in the unit cube, from its own child seed."""
    out = np.empty((stop - start, dims))
    for row, i in enumerate(range(start, stop)):
        out[row] = np.random.default_rng(injector_seed(seed, i)).random(dims)
    return out


def sobol_sample(study: Study) -> np.ndarray:
    """The Saltelli sample (first-order and total indices) in the unit cube, one row per
    parameter set: ``injectors * (D + 2)`` rows."""
    from SALib.sample import sobol

    return sobol.sample(salib_problem(study), study.injectors, calc_second_order=False,
                        scramble=True, seed=study.seed)


def salib_problem(study: Study) -> dict[str, Any]:
    # Sampled in the unit cube, mapped to each distribution by its inverse CDF
    # (Scatter.values), the same mapping as the Monte Carlo draws.
    return {"num_vars": len(study.scatter), "names": [s.name for s in study.scatter],
            "bounds": [[0.0, 1.0]] * len(study.scatter)}


def parameter_values(plan: Plan, start: int, stop: int, units: np.ndarray | None
                     ) -> np.ndarray:
    dims = len(plan.scatter)
    if units is None:
        units = unit_draws(plan.seed, start, stop, dims)
    values = np.empty((stop - start, dims))
    for d, s in enumerate(plan.scatter):
        values[:, d] = s.values(units[:, d])
    return values


def columns_of(plan: Plan) -> list[tuple[str, str]]:
    """The result columns (name, numpy dtype) of one row per (parameter set, operating point)."""
    cols = [("injector", "int64"), ("op", "int32"), ("program", "int32")]
    if plan.kind == "grid":
        cols.append(("energizing_time_us", "float64"))
    else:
        cols.append(("pattern", "str"))
    cols += [("quantity_mg", "float64"), ("hydraulic_delay_us", "float64"),
             ("injection_duration_us", "float64"), ("injected", "bool")]
    cols += [(name, "float64") for name in pulse_columns(plan)]
    cols += [(s.name, "float64") for s in plan.scatter]
    return cols


def pulse_columns(plan: Plan) -> list[str]:
    """A pattern study's per-pulse columns, by pulse label (NaN where a pattern has no
    pulse of that label)."""
    if plan.kind != "patterns":
        return []
    labels: list[str] = []
    for program in plan.programs:
        labels += [p.label for p in program.pulses if p.label not in labels]
    return [f"{label}_{what}" for label in labels
            for what in ("quantity_mg", "hydraulic_delay_us", "injection_duration_us")]


def run_batch(plan: Plan, batch: Batch, units: np.ndarray | None = None,
              keep_results: bool = False) -> dict[str, Any]:
    """Simulate one batch; returns its columns (numpy arrays) in (parameter set, program)
    order. Runs on a worker."""
    return run_batches(plan, [batch], units, keep_results)[0]


def run_batches(plan: Plan, batches: list[Batch], units: np.ndarray | None = None,
                keep_results: bool = False) -> list[dict[str, Any]]:
    """``run_batch`` for batches that differ only in their rail pressure (one task): each
    parameter set is drawn and built once for all of them. Runs on a worker."""
    first = batches[0]
    values = parameter_values(plan, first.set_start, first.set_stop, units)
    names = [s.name for s in plan.scatter]
    params_sets = [plan.base.replace(**dict(zip(names, row.tolist()))) if names else plan.base
                   for row in values]
    return [_run_rail(plan, b, values, params_sets, keep_results) for b in batches]


def _run_rail(plan: Plan, batch: Batch, values: np.ndarray, params_sets: list,
              keep_results: bool) -> dict[str, Any]:
    from vinjector.physics.shot import Injector, simulate_shot

    programs = plan.programs[batch.program_start:batch.program_stop]
    rail = plan.rails_pa[batch.rail_index]
    names = [s.name for s in plan.scatter]
    n_sets, n_prog = batch.set_stop - batch.set_start, len(programs)
    quantity, delay, duration, injected, results = [], [], [], [], []
    per_pulse = {name: [math.nan] * (n_sets * n_prog) for name in pulse_columns(plan)}
    row = 0
    for k in range(n_sets):
        params = params_sets[k]
        for program in programs:
            if plan.kind == "grid":
                r = simulate_shot(program.pulses[0].energizing_time_s, rail, params)
                quantity.append(r.quantity_mg)
                delay.append(_us(r.hydraulic_delay_s))
                duration.append(_us(r.injection_duration_s))
                injected.append(r.injected)
                if keep_results:
                    results.append(r)
            else:
                q, d, dur, inj = _fire_pattern(Injector(params), program, rail,
                                               per_pulse, row)
                quantity.append(q)
                delay.append(d)
                duration.append(dur)
                injected.append(inj)
            row += 1
    program_index = np.arange(batch.program_start, batch.program_stop, dtype=np.int32)
    cols: dict[str, Any] = {
        "injector": np.repeat(np.arange(batch.set_start, batch.set_stop, dtype=np.int64),
                              n_prog),
        "op": np.tile(batch.rail_index * len(plan.programs) + program_index, n_sets),
        "program": np.tile(program_index, n_sets),
    }
    if plan.kind == "grid":
        cols["energizing_time_us"] = np.tile(
            [p.pulses[0].energizing_time_s * 1e6 for p in programs], n_sets)
    else:
        cols["pattern"] = np.tile(np.array([p.name for p in programs], dtype=object), n_sets)
    cols["quantity_mg"] = np.array(quantity, dtype=np.float64)
    cols["hydraulic_delay_us"] = np.array(delay, dtype=np.float64)
    cols["injection_duration_us"] = np.array(duration, dtype=np.float64)
    cols["injected"] = np.array(injected, dtype=bool)
    for name, column in per_pulse.items():
        cols[name] = np.array(column, dtype=np.float64)
    for d, name in enumerate(names):
        cols[name] = np.repeat(values[:, d], n_prog)
    if keep_results:
        cols["_results"] = results
    return cols


def _fire_pattern(injector, program: Program, rail: float, per_pulse: dict, row: int):
    """A pattern's pulses on one injector (each continuing from the state the previous one
    left): total quantity, the first injecting pulse's delay, the summed durations."""
    start_s, total, delay, duration, injected = 0.0, 0.0, math.nan, 0.0, False
    for n, pulse in enumerate(program.pulses):
        if n:
            start_s += program.pulses[n - 1].energizing_time_s + pulse.dwell_s
        r = injector.fire(start_s, pulse.energizing_time_s, rail)
        total += r.quantity_mg
        if r.injected:
            if not injected:
                delay = _us(r.hydraulic_delay_s)
            injected = True
            duration += _us(r.injection_duration_s)
        per_pulse[f"{pulse.label}_quantity_mg"][row] = r.quantity_mg
        per_pulse[f"{pulse.label}_hydraulic_delay_us"][row] = _us(r.hydraulic_delay_s)
        per_pulse[f"{pulse.label}_injection_duration_us"][row] = _us(r.injection_duration_s)
    return total, delay, duration if injected else math.nan, injected


def _us(seconds: float | None) -> float:
    return math.nan if seconds is None else seconds * 1e6


def _map_target(study: Study, workers: int, batch_shots: int | None) -> int:
    """Shots per batch of a map."""
    return batch_shots or min(DEFAULT_BATCH_SHOTS,
                              max(MIN_BATCH_SHOTS, study.shots // (4 * max(1, int(workers)))))


def _split_operating_points(study: Study, workers: int, batch_shots: int | None) -> bool:
    """Whether the study is cut by operating points (a map) rather than by parameter sets."""
    per_set = sum(len(p.pulses) for p in study.programs)
    return (per_set >= _map_target(study, workers, batch_shots)
            or study.parameter_sets < GUIDED_FACTOR * max(1, int(workers)))


def plan_batches(study: Study, workers: int, batch_shots: int | None = None) -> list[Batch]:
    """Cut the study into batches, in the order they should run.

    A study of many parameter sets: one task per range of parameter sets, at every rail
    pressure (``group_tasks``), the ranges shrinking as the sets left do (guided
    self-scheduling: ``1/(GUIDED_FACTOR * workers)`` of what is left, between
    ``MIN_BATCH_SHOTS`` and ``batch_shots`` shots per task): few large tasks while there is
    much to do, small ones at the end so no worker waits long for the last. A study of few
    parameter sets with many operating points (a map), or of fewer sets than
    ``GUIDED_FACTOR * workers``: a batch per rail pressure, parameter set and range of the
    programs (about ``batch_shots`` shots), each a task of its own."""
    sets = study.parameter_sets
    per_set = sum(len(p.pulses) for p in study.programs)    # shots per set and rail
    largest = batch_shots or DEFAULT_BATCH_SHOTS
    batches = []
    n_rails = len(study.rails_pa)
    workers = max(1, int(workers))
    if _split_operating_points(study, workers, batch_shots):
        # Few parameter sets with many operating points (a map), or too few sets to keep
        # every worker busy: split by rail pressure and by programs, one task each
        # (``plan_tasks``).
        map_target = _map_target(study, workers, batch_shots)
        pulses = per_set / len(study.programs)
        step = max(1, int(map_target // pulses))
        for r in range(n_rails):
            for i in range(sets):
                for p0 in range(0, len(study.programs), step):
                    batches.append(Batch(r, i, i + 1, p0, min(p0 + step, len(study.programs))))
        return batches
    per_task_set = per_set * n_rails                    # a task's shots per parameter set
    most = max(1, largest // per_task_set)
    least = min(most, max(1, MIN_BATCH_SHOTS // per_task_set))
    start = 0
    while start < sets:
        left = sets - start
        n = min(left, max(least, min(most, -(-left // (GUIDED_FACTOR * workers)))))
        if left - n < least:                             # no crumb of a task at the end
            n = left
        for r in range(n_rails):
            batches.append(Batch(r, start, start + n, 0, len(study.programs)))
        start += n
    return batches


def plan_tasks(study: Study, workers: int, batch_shots: int | None = None
               ) -> list[list[Batch]]:
    """The study's tasks, in the order they should run, each the batches run together:
    a range of parameter sets with all its rail pressures (its draws made once); a map's
    batches one per task, so that its rail pressures run on every worker."""
    batches = plan_batches(study, workers, batch_shots)
    if _split_operating_points(study, workers, batch_shots):
        return [[b] for b in batches]
    return group_tasks(batches)


def group_tasks(batches: list[Batch]) -> list[list[Batch]]:
    """Batches that differ only in their rail pressure, as one task each."""
    groups: dict[tuple[int, int, int, int], list[Batch]] = {}
    for b in batches:
        groups.setdefault((b.set_start, b.set_stop, b.program_start, b.program_stop),
                          []).append(b)
    return list(groups.values())


class Sink(Protocol):
    def write(self, batch: Batch, columns: dict[str, Any]) -> None: ...


@contextlib.contextmanager
def dask_client(client=None, workers: int | None = None, scheduler: str | None = None
                ) -> Iterator[Any]:
    """The client a study runs on: the one given; one connected to ``scheduler``
    (``tcp://HOST:PORT``); or a ``LocalCluster`` of ``workers`` processes (default: all
    cores) that starts here and stops on leaving."""
    if client is not None:
        yield client
        return
    from distributed import Client

    if workers is not None and (isinstance(workers, bool) or int(workers) != workers
                                or workers < 1):
        raise UsageError(f"--workers {workers!r} is not a positive whole number of processes")
    if scheduler is not None:
        client = connect(scheduler)
        try:
            yield client
        finally:
            client.close()
        return
    cluster = local_cluster(int(workers or os.cpu_count() or 1))
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


def local_cluster(workers: int):
    """A ``LocalCluster`` of ``workers`` processes, one thread each, with
    ``LOCAL_CLUSTER_CONFIG`` (read by the scheduler, nannies and workers as they start)."""
    import warnings

    import dask
    from distributed import LocalCluster

    with dask.config.set(LOCAL_CLUSTER_CONFIG), warnings.catch_warnings():
        # The scheduler's HTTP server (health checks) takes another port if 8787 is taken.
        warnings.filterwarnings("ignore", "Port .* is already in use")
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address=None, silence_logs=logging.ERROR)


def connect(scheduler: str):
    """A client of an existing cluster; an unreachable one is bad input (one line)."""
    from distributed import Client

    if not isinstance(scheduler, str) or "://" not in scheduler:
        raise UsageError(f"--scheduler {scheduler!r} is not an address like "
                         "tcp://HOST:PORT")
    try:
        client = Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsageError(f"scheduler {scheduler} is unreachable: "
                         f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                         ) from None
    return client


def worker_count(client) -> int:
    return max(1, len(client.scheduler_info().get("workers", {})))


def warm_up(client) -> None:
    """Have every worker compile (or load) the solver before the study's clock starts."""
    client.run(_warm)


def _warm() -> None:
    from vinjector.physics.shot import simulate_shot

    simulate_shot(1e-3, 800e5)


def execute(study: Study, client, sink: Sink, *, batch_shots: int | None = None,
            progress: Callable[[int], None] | None = None,
            on_batch: Callable[[Batch], None] | None = None,
            keep_results: bool = False) -> int:
    """Run every batch of ``study`` on ``client``, handing each finished batch to ``sink``
    as it completes (never all held); returns the number of shots."""
    from distributed import as_completed

    plan = Plan.of(study)
    units = sobol_sample(study) if study.method == "sobol" else None
    # The plan goes with every task (a few kB): scattered data lost with a worker could not
    # be recomputed, a task's own arguments can.
    token = uuid.uuid4().hex[:12]
    futures = {}
    groups = plan_tasks(study, worker_count(client), batch_shots)
    for k, group in enumerate(groups):
        b = group[0]
        rows = None if units is None else units[b.set_start:b.set_stop]
        key = "-".join(g.key for g in group)
        # in the planned order: the large tasks first, the small ones last
        f = client.submit(run_batches, plan, group, rows, keep_results,
                          key=f"vinjector-sweep-{token}-{key}", pure=False,
                          priority=len(groups) - k)
        futures[f.key] = (f, group)
    pulses = {k: len(p.pulses) for k, p in enumerate(study.programs)}
    shots = 0
    # Results are fetched here, in this thread, one finished batch at a time: a failure to
    # fetch raises here instead of leaving as_completed waiting.
    ac = as_completed([f for f, _ in futures.values()])
    try:
        for future in ac:
            parts = future.result()
            _, group = futures.pop(future.key)
            for batch, columns in zip(group, parts):
                sink.write(batch, columns)
                n = (batch.set_stop - batch.set_start) * sum(
                    pulses[k] for k in range(batch.program_start, batch.program_stop))
                shots += n
                if progress is not None:
                    progress(n)
                if on_batch is not None:
                    on_batch(batch)
            future.release()
            del parts, columns
    finally:
        for f, _ in futures.values():       # interrupted: do not leave work on the cluster
            f.cancel()
    return shots
