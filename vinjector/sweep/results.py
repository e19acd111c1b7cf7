"""Where a study's rows go, and what is read back from them.

``RESULTS.parquet`` is a directory partitioned by rail pressure (hive style,
``rail_pressure_bar=800/``), one file per finished batch, written as batches complete
(each file is written aside and renamed, so a file present is complete). ``_study.json``
beside them describes the study. ``pyarrow.dataset.dataset(path, partitioning="hive")`` or
``pandas.read_parquet(path)`` reads it all.

The summary and the Sobol indices read one partition at a time (bounded memory: the largest
partition, not the study), sort its rows by (operating point, parameter set) so the figures
do not depend on the order batches finished in, and reduce each operating point.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vinjector.errors import UsageError
from vinjector.sweep.engine import Batch, Plan, columns_of, salib_problem
from vinjector.sweep.study import Study

PERCENTILES = (1, 5, 50, 95, 99)
QUANTITIES = (("quantity_mg", "quantity (mg)"),
              ("hydraulic_delay_us", "hydraulic delay (us)"),
              ("injection_duration_us", "injection duration (us)"))
STUDY_FILE = "_study.json"


def partition_name(rail_pa: float) -> str:
    return f"rail_pressure_bar={rail_pa / 1e5:g}"


def arrow_schema(study: Study):
    import pyarrow as pa

    types = {"int64": pa.int64(), "int32": pa.int32(), "float64": pa.float64(),
             "bool": pa.bool_(), "str": pa.string()}
    return pa.schema([(name, types[dtype]) for name, dtype in columns_of(Plan.of(study))])


def check_output(path: str | os.PathLike) -> Path:
    """``path`` may take a study's results: absent, empty, or a previous study's results
    (which are replaced); anything else is refused (nothing of the user's is deleted)."""
    path = Path(path)
    if path.exists():
        if not path.is_dir() or (any(path.iterdir()) and not (path / STUDY_FILE).exists()):
            raise UsageError(f"--out {path} exists and is not a sweep result directory; "
                             "choose another path")
    elif not path.resolve().parent.is_dir():
        raise UsageError(f"--out {path}: directory {path.parent} does not exist")
    return path


def prepare_output(path: str | os.PathLike) -> Path:
    """An empty results directory at ``path`` (see ``check_output``)."""
    path = check_output(path)
    if path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)
    return path


class ParquetSink:
    """Writes each finished batch as one Parquet file in its rail pressure's partition."""

    def __init__(self, path: str | os.PathLike, study: Study):
        self.path = prepare_output(path)
        self.study = study
        self.schema = arrow_schema(study)
        (self.path / STUDY_FILE).write_text(json.dumps(study.to_dict(), indent=2))
        for rail in study.rails_pa:
            (self.path / partition_name(rail)).mkdir()
        # Dictionary encoding only where values repeat as text (a pattern's name): on the
        # numeric columns it made the files larger and cost ~1 ms of the client's CPU per file.
        self.dictionary = [f.name for f in self.schema if f.type == "string"]

    def write(self, batch: Batch, columns: dict[str, Any]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({name: pa.array(columns[name], type=self.schema.field(name).type)
                          for name in self.schema.names}, schema=self.schema)
        folder = self.path / partition_name(self.study.rails_pa[batch.rail_index])
        final = folder / f"batch-{batch.set_start:09d}-{batch.program_start:05d}.parquet"
        aside = folder / f".{final.name}.tmp"    # hidden from readers until complete
        pq.write_table(table, aside, compression="zstd", use_dictionary=self.dictionary)
        os.replace(aside, final)


class MemorySink:
    """Keeps the rows (for ``vinjector map``: one injector, a few thousand shots)."""

    def __init__(self):
        self.parts: list[tuple[Batch, dict[str, Any]]] = []

    def write(self, batch: Batch, columns: dict[str, Any]) -> None:
        self.parts.append((batch, columns))

    def column(self, name: str) -> np.ndarray:
        return np.concatenate([c[name] for _, c in self.parts])

    def results(self) -> list:
        return [r for _, c in self.parts for r in c.get("_results", [])]


def read_partition(path: Path, study: Study, rail_index: int, columns: list[str]
                   ) -> dict[str, np.ndarray]:
    """One rail pressure's rows, sorted by (operating point, parameter set)."""
    import pyarrow.dataset as ds

    folder = Path(path) / partition_name(study.rails_pa[rail_index])
    table = ds.dataset(str(folder), format="parquet").to_table(
        columns=sorted(set(columns) | {"op", "injector"}))
    cols = {name: table.column(name).to_numpy(zero_copy_only=False) for name in
            table.column_names}
    order = np.lexsort((cols["injector"], cols["op"]))
    return {name: value[order] for name, value in cols.items()}


def _stats(values: np.ndarray) -> dict[str, float | None]:
    values = values[np.isfinite(values)]
    out: dict[str, float | None] = {"n": int(values.size)}
    if not values.size:
        out.update({"mean": None, "std": None}, **{f"p{p}": None for p in PERCENTILES})
        return out
    out["mean"] = float(np.mean(values))
    out["std"] = float(np.std(values, ddof=1)) if values.size > 1 else None
    for p, v in zip(PERCENTILES, np.percentile(values, PERCENTILES)):
        out[f"p{p}"] = float(v)
    return out


def summarize(path: str | os.PathLike, study: Study) -> list[dict[str, Any]]:
    """One entry per operating point: its rail pressure, program, how many shots injected,
    and mean, std, P1/P5/P50/P95/P99 of quantity, hydraulic delay and duration (delay and
    duration over the shots that injected)."""
    rows = []
    n_prog = len(study.programs)
    expected = study.parameter_sets
    for r, rail in enumerate(study.rails_pa):
        cols = read_partition(Path(path), study, r, [q for q, _ in QUANTITIES] + ["injected"])
        bounds = np.searchsorted(cols["op"], r * n_prog + np.arange(n_prog + 1))
        for k, program in enumerate(study.programs):
            sl = slice(bounds[k], bounds[k + 1])
            n = int(sl.stop - sl.start)
            if n != expected:
                raise ValueError(f"{path}: operating point {r * n_prog + k} has {n} rows, "
                                 f"expected {expected} (an incomplete result directory)")
            entry: dict[str, Any] = {"op": r * n_prog + k, "rail_pressure_bar": rail / 1e5,
                                     "program": program.name}
            if study.kind == "grid":
                entry["energizing_time_us"] = program.pulses[0].energizing_time_s * 1e6
            entry["shots"] = n
            entry["injected_share"] = float(np.mean(cols["injected"][sl]))
            for name, _ in QUANTITIES:
                entry[name] = _stats(cols[name][sl])
            rows.append(entry)
    return rows


def sobol_indices(path: str | os.PathLike, study: Study, quantity: str = "quantity_mg"
                  ) -> list[dict[str, Any]]:
    """First-order and total Sobol indices (SALib, with their 95 % confidence half-widths)
    of each scattered parameter at each operating point. An operating point where the
    quantity does not vary (nothing injected) has no indices (None)."""
    from SALib.analyze import sobol

    problem = salib_problem(study)
    out = []
    n_prog = len(study.programs)
    for r, rail in enumerate(study.rails_pa):
        cols = read_partition(Path(path), study, r, [quantity])
        bounds = np.searchsorted(cols["op"], r * n_prog + np.arange(n_prog + 1))
        for k, program in enumerate(study.programs):
            y = cols[quantity][bounds[k]:bounds[k + 1]]
            entry: dict[str, Any] = {"op": r * n_prog + k, "rail_pressure_bar": rail / 1e5,
                                     "program": program.name}
            if study.kind == "grid":
                entry["energizing_time_us"] = program.pulses[0].energizing_time_s * 1e6
            entry["variance"] = float(np.var(y)) if y.size else None
            indices = {}
            if y.size and np.all(np.isfinite(y)) and np.var(y) > 0:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    res = sobol.analyze(problem, y, calc_second_order=False,
                                        seed=study.seed)
                for d, s in enumerate(study.scatter):
                    indices[s.name] = {"S1": _num(res["S1"][d]),
                                       "S1_conf": _num(res["S1_conf"][d]),
                                       "ST": _num(res["ST"][d]),
                                       "ST_conf": _num(res["ST_conf"][d])}
            else:
                indices = {s.name: {"S1": None, "S1_conf": None, "ST": None,
                                    "ST_conf": None} for s in study.scatter}
            entry["indices"] = indices
            out.append(entry)
    return out


def _num(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass
class SweepResult:
    """What ``vinjector.sweep.run`` returns."""

    study: Study
    path: Path
    summary: list[dict[str, Any]]
    sobol: list[dict[str, Any]] | None = None
    shots: int = 0
    workers: int = 0
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"study": {k: v for k, v in self.study.to_dict().items()
                          if k != "base_parameters"},
                "path": str(self.path), "shots": self.shots, "workers": self.workers,
                "wall_s": self.wall_s, "summary": self.summary, "sobol": self.sobol}

    def table(self) -> "Any":
        """The rows as a pyarrow Table (all of them: for studies that fit in memory)."""
        import pyarrow.dataset as ds

        return ds.dataset(str(self.path), format="parquet", partitioning="hive").to_table()
