"""``vinjector.sweep.run``: a study from start to summary, for notebooks and the CLI."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Callable

from vinjector.sweep.engine import dask_client, execute, worker_count
from vinjector.sweep.results import ParquetSink, check_output, SweepResult, sobol_indices, summarize
from vinjector.sweep.study import Study, load_study


def run(study: Study | str | os.PathLike, out: str | os.PathLike = "sweep.parquet", *,
        client=None, workers: int | None = None, scheduler: str | None = None,
        injectors: int | None = None, progress: bool | Callable[[int], None] = False,
        batch_shots: int | None = None,
        on_batch: Callable[[Any], None] | None = None) -> SweepResult:
    """Run ``study`` (a ``Study`` or a study file) and write its rows to ``out``.

    The cluster: ``client`` (a ``distributed.Client`` you made), else ``scheduler``
    (``tcp://HOST:PORT`` of a running one), else a ``LocalCluster`` of ``workers`` processes
    (default all cores) started and stopped here. ``injectors`` overrides the study's count.
    ``progress``: True for a tqdm bar, or a callable taking the shots of each finished batch.
    Returns the summary per operating point (and the Sobol indices for a Sobol study) and
    the path of the Parquet results."""
    if not isinstance(study, Study):
        study = load_study(study)
    if injectors is not None:
        study = study.with_injectors(injectors)
    check_output(out)                 # before a cluster starts
    bar = None
    if progress is True:
        from tqdm import tqdm

        bar = tqdm(total=study.shots, unit="shot", desc=study.name, disable=None)
        update = bar.update
    else:
        update = progress or None
    try:
        with dask_client(client, workers, scheduler) as c:
            sink = ParquetSink(out, study)        # only once the cluster is there
            start = time.perf_counter()
            shots = execute(study, c, sink, batch_shots=batch_shots, progress=update,
                            on_batch=on_batch)
            wall = time.perf_counter() - start
            n_workers = worker_count(c)
    finally:
        if bar is not None:
            bar.close()
    path = Path(out)
    summary = summarize(path, study)
    sobol = sobol_indices(path, study) if study.method == "sobol" else None
    return SweepResult(study=study, path=path, summary=summary, sobol=sobol, shots=shots,
                       workers=n_workers, wall_s=wall)
