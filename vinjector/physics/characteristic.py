"""The injector characteristic: quantity against energizing time, one curve per rail pressure.

The map calibration engineers work from. Shots are independent, so rail pressures are
spread over worker processes.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from vinjector.physics.parameters import InjectorParameters
from vinjector.physics.shot import simulate_shot


@dataclass
class CharacteristicMap:
    energizing_time_s: np.ndarray        # (n_et,)
    rail_pressure_pa: np.ndarray         # (n_rail,)
    quantity_mg: np.ndarray              # (n_rail, n_et)
    hydraulic_delay_s: np.ndarray        # nan where no injection
    injection_duration_s: np.ndarray
    results: list = field(default_factory=list)   # every ShotResult, when asked to keep them


def _row(args):
    params, rail, ets, keep = args
    q, d, dur, results = [], [], [], []
    for et in ets:
        r = simulate_shot(float(et), float(rail), params)
        q.append(r.quantity_mg)
        d.append(np.nan if r.hydraulic_delay_s is None else r.hydraulic_delay_s)
        dur.append(np.nan if r.injection_duration_s is None else r.injection_duration_s)
        if keep:
            results.append(r)
    return q, d, dur, results


def characteristic_map(params: InjectorParameters, energizing_time_s: np.ndarray,
                       rail_pressure_pa: np.ndarray, workers: int | None = None,
                       progress: Callable[[int], None] | None = None,
                       keep_results: bool = False) -> CharacteristicMap:
    ets = np.asarray(energizing_time_s, dtype=float)
    rails = np.asarray(rail_pressure_pa, dtype=float)
    for rail in rails:     # fail fast, before any worker starts
        simulate_shot(0.0, float(rail), params)
    workers = workers or os.cpu_count() or 1
    jobs = [(params, rail, ets, keep_results) for rail in rails]
    rows = []
    if workers == 1 or len(rails) == 1:
        for job in jobs:
            rows.append(_row(job))
            if progress:
                progress(len(ets))
    else:
        with ProcessPoolExecutor(max_workers=min(workers, len(rails))) as pool:
            for row in pool.map(_row, jobs):
                rows.append(row)
                if progress:
                    progress(len(ets))
    q = np.array([r[0] for r in rows])
    d = np.array([r[1] for r in rows])
    dur = np.array([r[2] for r in rows])
    results = [r for row in rows for r in row[3]]
    return CharacteristicMap(ets, rails, q, d, dur, results)
