"""Same study, same seed: the same rows, bit for bit, however and wherever it runs.

Real clusters of worker processes: a LocalCluster with 1 and 2 workers, an external
``dask scheduler`` with two ``dask worker`` processes, and a LocalCluster that loses a worker
(SIGKILL) in the middle of the study.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.dataset as ds
import pytest

from vinjector.sweep import make_study, run
from vinjector.sweep.engine import (DEFAULT_BATCH_SHOTS, MIN_BATCH_SHOTS, Batch, Plan,
                                    dask_client, group_tasks, plan_batches, plan_tasks,
                                    run_batch, run_batches)

BIN = Path(sys.executable).parent

STUDY = make_study(
    name="determinism", injector="paper", injectors=60, seed=2024,
    energizing_time_s=["0.6ms", "0.8ms", "1.5ms"], rail_pressure_pa=["500bar", "1200bar"],
    scatter={"nozzle_hole_diameter_m": {"distribution": "normal", "sigma": "2%"},
             "outlet_orifice_diameter_m": {"distribution": "uniform", "within": "3%"},
             "armature_spring_preload_n": {"distribution": "normal", "sigma": 1.0,
                                           "truncate": 2}})
BATCH_SHOTS = 15        # many batches: the split differs from the in-process one


def rows(path) -> dict[str, np.ndarray]:
    table = ds.dataset(str(path), format="parquet", partitioning="hive").to_table()
    cols = {n: table.column(n).to_numpy(zero_copy_only=False) for n in table.column_names}
    order = np.lexsort((cols["injector"], cols["op"]))
    return {n: v[order] for n, v in cols.items()}


def assert_bitwise_equal(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for name in a:
        x, y = np.asarray(a[name]), np.asarray(b[name])
        assert x.shape == y.shape, name
        if x.dtype.kind == "f":
            assert np.array_equal(x.view(np.int64), y.view(np.int64)), name
        else:
            assert np.array_equal(x, y), name


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    """The study in this process, one batch per rail pressure: no Dask at all."""
    plan = Plan.of(STUDY)
    parts = [run_batch(plan, Batch(r, 0, STUDY.injectors, 0, len(STUDY.programs)))
             for r in range(len(STUDY.rails_pa))]
    cols = {n: np.concatenate([p[n] for p in parts]) for n in parts[0]}
    cols["rail_pressure_bar"] = np.repeat([int(r / 1e5) for r in STUDY.rails_pa],
                                          [len(p["op"]) for p in parts]).astype(np.int32)
    order = np.lexsort((cols["injector"], cols["op"]))
    return {n: v[order] for n, v in cols.items()}


def test_rows_are_complete(reference):
    assert len(reference["op"]) == STUDY.shots == 60 * 6
    assert np.all(np.isfinite(reference["quantity_mg"]))
    # the scatter shows in the rows: injectors differ at every operating point
    assert np.std(reference["quantity_mg"][reference["op"] == 5]) > 0


@pytest.mark.parametrize("workers", [1, 2])
def test_local_cluster_gives_the_same_rows(tmp_path, reference, workers):
    result = run(STUDY, tmp_path / "r.parquet", workers=workers, batch_shots=BATCH_SHOTS)
    assert result.workers == workers and result.shots == STUDY.shots
    assert_bitwise_equal(rows(result.path), reference)
    files = list((tmp_path / "r.parquet").glob("rail_pressure_bar=*/*.parquet"))
    assert len(files) > 2 * len(STUDY.rails_pa)       # written batch by batch


def _fleet(injectors: int):
    return make_study(name="plan", injector="paper", injectors=injectors, seed=1,
                      energizing_time_s="0.5ms:3ms:0.25ms",
                      rail_pressure_pa=["500bar", "1000bar", "1500bar", "2000bar"],
                      scatter={"nozzle_hole_diameter_m": {"distribution": "normal",
                                                          "sigma": "1%"}})


@pytest.mark.parametrize("injectors, workers", [(800, 1), (800, 2), (22_728, 2), (60, 2),
                                                (5, 3), (3000, 7)])
def test_tasks_cover_every_shot_once_and_shrink_towards_the_end(injectors, workers):
    study = _fleet(injectors)
    batches = plan_batches(study, workers)
    seen = np.zeros((len(study.rails_pa), study.parameter_sets, len(study.programs)), int)
    for b in batches:
        seen[b.rail_index, b.set_start:b.set_stop, b.program_start:b.program_stop] += 1
    assert np.all(seen == 1)
    shots = [(g[0].set_stop - g[0].set_start) * 11 * len(g) for g in group_tasks(batches)]
    assert all(len(g) == len(study.rails_pa) for g in group_tasks(batches))
    assert max(shots) <= DEFAULT_BATCH_SHOTS
    # large first, shrinking (the last may take in a remainder smaller than the smallest)
    assert shots[:-1] == sorted(shots[:-1], reverse=True)
    if study.shots > 20 * MIN_BATCH_SHOTS * workers:
        # no worker's last task is longer than a tenth of its share of the work
        assert max(shots[-workers:]) <= min(2 * MIN_BATCH_SHOTS, study.shots / workers / 10)
    if study.shots > 4 * DEFAULT_BATCH_SHOTS * workers:
        assert shots[0] > DEFAULT_BATCH_SHOTS / 2         # few large tasks, not many small


@pytest.mark.parametrize("workers", [1, 2, 4])
def test_a_map_runs_on_every_worker(workers):
    """`vinjector map` is one injector: its rail pressures are tasks of their own (they
    were one task, so a map ran on one worker whatever --workers said)."""
    import vinjector
    from vinjector.sweep.study import grid_study

    ets = np.arange(100e-6, 3001e-6, 50e-6)
    rails = np.arange(250e5, 2001e5, 250e5)
    study = grid_study(vinjector.default_parameters(), ets, rails)
    tasks = plan_tasks(study, workers)
    assert len(tasks) >= len(rails)
    assert all(len({b.rail_index for b in task}) == 1 for task in tasks)
    seen = np.zeros((len(rails), len(ets)), int)
    for task in tasks:
        for b in task:
            seen[b.rail_index, b.program_start:b.program_stop] += 1
    assert np.all(seen == 1)


def test_rows_do_not_depend_on_the_default_split(reference):
    """The default plan's tasks (guided sizes), run in-process in reverse order, give the
    reference's rows."""
    plan = Plan.of(STUDY)
    parts = []
    for group in reversed(plan_tasks(STUDY, workers=3, batch_shots=40)):
        for batch, cols in zip(group, run_batches(plan, group)):
            cols["rail_pressure_bar"] = np.full(len(cols["op"]),
                                                int(STUDY.rails_pa[batch.rail_index] / 1e5),
                                                dtype=np.int32)
            parts.append(cols)
    assert len(parts) > 2 * len(STUDY.rails_pa)
    cols = {n: np.concatenate([p[n] for p in parts]) for n in parts[0]}
    order = np.lexsort((cols["injector"], cols["op"]))
    assert_bitwise_equal({n: v[order] for n, v in cols.items()}, reference)


def test_the_local_cluster_runs_with_slow_housekeeping():
    """The engine's own cluster: event-loop tick, system monitor and the nannies' memory
    check at LOCAL_CLUSTER_CONFIG's intervals in the scheduler, nannies and workers."""
    with dask_client(workers=1) as client:
        def intervals(server):
            pcs = server.periodic_callbacks
            return (pcs["tick"].callback_time, pcs["monitor"].callback_time,
                    pcs["memory_monitor"].callback_time if "memory_monitor" in pcs else None)

        scheduler = client.run_on_scheduler(lambda dask_scheduler: intervals(dask_scheduler))
        worker = list(client.run(lambda dask_worker: intervals(dask_worker)).values())[0]
        nanny = [intervals(n) for n in client.cluster.workers.values()][0]
    assert scheduler[:2] == worker[:2] == nanny[:2] == (1000, 2000)
    assert nanny[2] == 1000


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def external_cluster(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--no-dashboard"], cwd=tmp_path, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    for _ in range(2):
        procs.append(subprocess.Popen(
            [str(BIN / "dask"), "worker", address, "--nthreads", "1", "--no-dashboard",
             "--host", "127.0.0.1"], cwd=tmp_path, env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    try:
        from distributed import Client

        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(address, timeout="2s") as c:
                    c.wait_for_workers(2, timeout=60)
                break
            except (OSError, TimeoutError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


@pytest.mark.slow
def test_external_scheduler_with_two_worker_processes(tmp_path, reference, external_cluster):
    result = run(STUDY, tmp_path / "r.parquet", scheduler=external_cluster,
                 batch_shots=BATCH_SHOTS)
    assert result.workers == 2
    assert_bitwise_equal(rows(result.path), reference)


@pytest.mark.slow
def test_map_on_the_external_scheduler(tmp_path, external_cluster, capsys):
    import vinjector
    from vinjector.cli import main

    csv = tmp_path / "m.csv"
    assert main(["map", "--et", "1ms:2ms:1ms", "--rail", "600bar", "--out", str(csv),
                 "--scheduler", external_cluster]) == 0
    rows = [r.split(",") for r in csv.read_text().splitlines()[1:]]
    assert [r[1] for r in rows] == ["1000", "2000"]
    for r in rows:
        shot = vinjector.simulate_shot(float(r[1]) * 1e-6, 600e5)
        assert r[2] == f"{shot.quantity_mg:.4f}"


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:Port .* is already in use")
def test_a_worker_killed_mid_study_costs_only_time(tmp_path, reference):
    from distributed import Client, LocalCluster

    killed, lost = [], []

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        pids = client.run(os.getpid)

        def kill_one(batch):
            if not killed:
                # the worker with work in hand (running, or finished and not yet fetched)
                busy = client.processing()
                held = client.has_what()
                address = max(pids, key=lambda a: len(busy.get(a, ())) + len(held.get(a, ())))
                lost.append(len(busy.get(address, ())) + len(held.get(address, ())))
                os.kill(pids[address], signal.SIGKILL)
                killed.append(pids[address])

        done = []
        result = run(STUDY, tmp_path / "r.parquet", client=client, batch_shots=BATCH_SHOTS,
                     on_batch=lambda b: (done.append(b), kill_one(b)))
        assert killed and lost[0] > 0        # it died with batches in hand
        # the killed worker is gone (its nanny started a new one)
        assert killed[0] not in client.run(os.getpid).values()
    assert len(done) == len(set(done))           # every batch written once
    assert_bitwise_equal(rows(result.path), reference)
    # and the summary, computed from the rows, is the same as from an undisturbed run
    from vinjector.sweep import summarize

    calm = run(STUDY, tmp_path / "calm.parquet", workers=1, batch_shots=200)
    assert summarize(result.path, STUDY) == summarize(calm.path, STUDY)
