"""The sweep engine: shots/s on 1 and 2 workers, the Dask path's overhead against a plain
loop, and the client's memory over a 1,000,000-shot study.

    .venv/bin/python benchmarks/bench_sweep.py [--injectors 800] [--million]

Targets (issue 12): efficiency at 2 workers >= 85 %; per-shot overhead of the Dask path
against a plain in-process loop <= 15 %; a 1,000,000-shot study keeps the client's peak RSS
under 1 GB.

Every figure is given twice: by wall clock (what a user sees, distorted when the machine is
shared) and by CPU time (the worker processes' CPU seconds, measured in the workers, plus the
client's), which other load on the machine barely moves. The cluster's start is not counted.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import os
import resource
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MILLION_INJECTORS = 22_728      # x 44 operating points = 1,000,032 shots


def study(injectors: int, name: str = "bench"):
    from vinjector.sweep import make_study

    return make_study(
        name=name, injector="paper", injectors=injectors, seed=1,
        energizing_time_s="0.5ms:3ms:0.25ms", rail_pressure_pa=["500bar", "1000bar",
                                                                "1500bar", "2000bar"],
        scatter={"nozzle_hole_diameter_m": {"distribution": "normal", "sigma": "1%"},
                 "outlet_orifice_diameter_m": {"distribution": "normal", "sigma": "1.5%"},
                 "armature_spring_preload_n": {"distribution": "normal", "sigma": "3%"},
                 "coil_resistance_20c_ohm": {"distribution": "uniform", "within": "5%"}})


def plain_loop(s) -> tuple[float, float]:
    """The same shots with nothing around them: draw, replace, simulate_shot. Returns
    (wall s, CPU s)."""
    import numpy as np

    from vinjector import simulate_shot
    from vinjector.sweep.engine import Plan, parameter_values

    plan = Plan.of(s)
    names = [x.name for x in s.scatter]
    simulate_shot(1e-3, 800e5)
    wall, cpu = time.perf_counter(), time.process_time()
    values = parameter_values(plan, 0, s.injectors, None)
    total = 0.0
    for k in range(s.injectors):
        params = s.base.replace(**dict(zip(names, values[k].tolist())))
        for rail in s.rails_pa:
            for program in s.programs:
                total += simulate_shot(program.pulses[0].energizing_time_s, rail,
                                       params).quantity_mg
    assert np.isfinite(total)
    return time.perf_counter() - wall, time.process_time() - cpu


def interleaved(s, chunk: int = 40) -> tuple[float, float]:
    """CPU s of the engine's batch function and of the plain loop over the same shots,
    alternating every ``chunk`` injectors (a task of ``chunk`` injectors at every rail
    pressure, as the engine groups them), so other load on the machine hits both alike."""
    from vinjector import simulate_shot
    from vinjector.sweep.engine import Batch, Plan, parameter_values, run_batch, run_batches

    plan = Plan.of(s)
    names = [x.name for x in s.scatter]
    n_prog = len(s.programs)
    run_batch(plan, Batch(0, 0, 1, 0, n_prog))
    engine = plain = 0.0
    for i0 in range(0, s.injectors, chunk):
        i1 = min(i0 + chunk, s.injectors)
        t = time.process_time()
        run_batches(plan, [Batch(r, i0, i1, 0, n_prog) for r in range(len(s.rails_pa))])
        engine += time.process_time() - t
        t = time.process_time()
        values = parameter_values(plan, i0, i1, None)
        for k in range(i1 - i0):
            params = s.base.replace(**dict(zip(names, values[k].tolist())))
            for rail in s.rails_pa:
                for program in s.programs:
                    simulate_shot(program.pulses[0].energizing_time_s, rail, params)
        plain += time.process_time() - t
    return engine, plain


def engine_cluster(workers: int):
    """The engine's own LocalCluster (its configuration); on a version without
    ``local_cluster`` (the base of an A/B comparison), made as that version's engine did."""
    try:
        from vinjector.sweep.engine import local_cluster
    except ImportError:
        import dask
        from distributed import LocalCluster

        with dask.config.set({"distributed.worker.profile.enabled": False}), \
                warnings.catch_warnings():
            warnings.filterwarnings("ignore", "Port .* is already in use")
            return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                dashboard_address=None, silence_logs=logging.ERROR)
    return local_cluster(workers)


def _loop_cpu(shots: int, queue) -> None:
    from vinjector import simulate_shot

    simulate_shot(1e-3, 800e5)
    t = time.process_time()
    for k in range(shots):
        simulate_shot(0.5e-3 + (k % 11) * 0.25e-3, (500 + (k % 4) * 500) * 1e5)
    queue.put(time.process_time() - t)


def loops_at_once(shots: int) -> tuple[float, float]:
    """CPU s per shot of a plain loop in one process alone, and in each of two processes at
    once: what two workers cost each other on this machine's cores (caches, memory, a
    virtual machine's shared physical cores) with nothing of Dask around them."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    out = []
    for k in (1, 2):
        q = ctx.Queue()
        procs = [ctx.Process(target=_loop_cpu, args=(shots, q)) for _ in range(k)]
        for p in procs:
            p.start()
        cpu = [q.get() for _ in procs]
        for p in procs:
            p.join()
        out.append(statistics.mean(cpu) / shots)
    return out[0], out[1]


def worker_cpu(client) -> float:
    return sum(client.run(time.process_time).values())


def cluster(workers: int):
    from distributed import Client

    from vinjector.sweep import run
    from vinjector.sweep.engine import warm_up

    c = engine_cluster(workers)
    client = Client(c)
    warm_up(client)
    with tempfile.TemporaryDirectory() as tmp:
        # a small study first: imports and first calls in workers and client
        run(study(2 * workers, name="warm-up"), Path(tmp) / "w.parquet", client=client)
    return c, client


def dask_run(s, client) -> dict:
    from vinjector.sweep import run
    from vinjector.sweep.engine import worker_count

    with tempfile.TemporaryDirectory() as tmp:
        w0, c0, k0 = worker_cpu(client), time.process_time(), time.perf_counter()
        result = run(s, Path(tmp) / "r.parquet", client=client)
        wall = result.wall_s          # submit to last batch written (no summary)
        worker_s = worker_cpu(client) - w0
        client_s = time.process_time() - c0
        total_wall = time.perf_counter() - k0
    return {"workers": worker_count(client), "shots": result.shots, "wall_s": wall,
            "with_summary_s": total_wall, "worker_cpu_s": worker_s,
            "client_cpu_s": client_s}


def million(injectors: int, workers: int) -> dict:
    """Runs in a fresh process so its peak RSS is the client's alone (the workers are
    separate processes and not counted in RUSAGE_SELF)."""
    code = f"""
import json, resource, sys, tempfile, time
sys.path.insert(0, {str(ROOT / 'benchmarks')!r})
from bench_sweep import study
from vinjector.sweep import run
s = study({injectors}, name="million")
with tempfile.TemporaryDirectory() as tmp:
    t = time.perf_counter()
    r = run(s, tmp + "/r.parquet", workers={workers})
    total = time.perf_counter() - t
    files = len(list(__import__("pathlib").Path(tmp, "r.parquet").rglob("*.parquet")))
    size = sum(p.stat().st_size for p in __import__("pathlib").Path(tmp).rglob("*.parquet"))
print(json.dumps({{"shots": r.shots, "wall_s": r.wall_s, "total_s": total,
                  "files": files, "parquet_mb": size / 1e6, "summary_rows": len(r.summary),
                  "client_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
                  / 1024, "client_cpu_s": time.process_time()}}))
"""
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--injectors", type=int, default=800,
                        help="injectors of the scaling study (x 44 operating points)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="alternating repetitions; medians are reported")
    parser.add_argument("--million", action="store_true",
                        help="also the 1,000,000-shot memory check (~1 min on 2 free cores)")
    parser.add_argument("--only-million", action="store_true",
                        help="the 1,000,000-shot memory check alone")
    args = parser.parse_args()
    if args.only_million:
        print_million(million(MILLION_INJECTORS, 2))
        return 0
    s = study(args.injectors)
    print(f"study: {s.injectors} injectors x {s.operating_points} operating points = "
          f"{s.shots} shots; {os.cpu_count()} cores")
    loops, runs, pairs = [], {1: [], 2: []}, []
    # Alternate the three, so the other load on the machine hits each alike; one cluster
    # at a time, started (and warmed up) before its clock starts.
    for rep in range(args.repeats):
        loops.append(plain_loop(s))
        pairs.append(loops_at_once(min(s.shots // 4, 5000)))
        for w in (1, 2):
            c, client = cluster(w)
            try:
                runs[w].append(dask_run(s, client))
            finally:
                client.close()
                c.close()
    engine_cpu, plain_cpu = interleaved(s)
    med = statistics.median
    loop_wall, loop_cpu = med(x[0] for x in loops), med(x[1] for x in loops)
    print(f"plain in-process loop: {s.shots / loop_wall:,.0f} shots/s wall, "
          f"{loop_cpu / s.shots * 1e6:.1f} CPU-us/shot (median of {args.repeats})")
    agg = {}
    for w in (1, 2):
        r = {k: med(x[k] for x in runs[w]) for k in ("wall_s", "with_summary_s",
                                                       "worker_cpu_s", "client_cpu_s")}
        r["shots"] = s.shots
        agg[w] = r
        cpu = r["worker_cpu_s"] + r["client_cpu_s"]
        print(f"dask, {w} worker(s): {s.shots / r['wall_s']:,.0f} shots/s wall "
              f"({r['wall_s']:.2f} s; with the summary {r['with_summary_s']:.2f} s), "
              f"workers {r['worker_cpu_s']:.2f} CPU-s + client {r['client_cpu_s']:.2f} CPU-s "
              f"= {cpu / s.shots * 1e6:.1f} CPU-us/shot; "
              f"{s.shots / r['worker_cpu_s'] / w * w:,.0f} shots per worker-CPU-s")
    one, two = agg[1], agg[2]
    eff_wall = (s.shots / two["wall_s"]) / (2 * s.shots / one["wall_s"])
    eff_cpu = one["worker_cpu_s"] / two["worker_cpu_s"]
    print(f"efficiency at 2 workers: {eff_wall * 100:.0f} % by wall clock, "
          f"{eff_cpu * 100:.0f} % by worker CPU per shot (target >= 85 %)")
    alone, both = med(x[0] for x in pairs), med(x[1] for x in pairs)
    print(f"  two plain loops at once (no Dask): {alone * 1e6:.0f} CPU-us/shot alone, "
          f"{both * 1e6:.0f} each of two at once: {alone / both * 100:.0f} % (the "
          f"machine's own ceiling of the CPU efficiency)")
    print(f"  client process (scheduler, nannies, result fetching, Parquet writes): "
          + ", ".join(f"{agg[w]['client_cpu_s'] / s.shots * 1e3 * 1e3:.0f} CPU-ms per "
                      f"1,000 shots with {w} worker(s) "
                      f"({agg[w]['client_cpu_s'] / agg[w]['with_summary_s']:.3f} core)"
                      for w in (1, 2)))
    over_wall = one["wall_s"] / loop_wall - 1
    over_cpu = (one["worker_cpu_s"] + one["client_cpu_s"]) / loop_cpu - 1
    over_worker = one["worker_cpu_s"] / loop_cpu - 1
    print(f"Dask path against the plain loop, per shot: {over_wall * 100:+.1f} % wall "
          f"(1 worker), {over_cpu * 100:+.1f} % CPU (worker + client), "
          f"{over_worker * 100:+.1f} % CPU of the worker alone (target <= 15 %)")
    print(f"the engine's batch function against the plain loop, in this process, "
          f"alternating every 40 injectors: {(engine_cpu / plain_cpu - 1) * 100:+.1f} % CPU")
    if args.million:
        print_million(million(MILLION_INJECTORS, 2))
    return 0


def print_million(m: dict) -> None:
    print(f"1,000,000-shot study ({m['shots']:,} shots, 2 workers): {m['wall_s']:.0f} s "
          f"({m['shots'] / m['wall_s']:,.0f} shots/s), {m['files']} Parquet files, "
          f"{m['parquet_mb']:.0f} MB, summary of {m['summary_rows']} operating points; "
          f"client peak RSS {m['client_peak_rss_mb']:.0f} MB (target < 1024 MB), "
          f"client CPU {m['client_cpu_s']:.1f} s")


if __name__ == "__main__":
    sys.exit(main())
