"""Fleet studies: injector scatter, Monte Carlo and Sobol sensitivity sweeps on Dask.

``load_study(path)`` reads a study file (docs/sweep.md), ``make_study(...)`` builds one in
Python, ``run(study, out, client=None)`` runs it on a Dask cluster (a ``LocalCluster`` on
this machine's cores by default) and returns the summary and the Parquet path.
"""

from vinjector.sweep.api import run
from vinjector.sweep.results import SweepResult, sobol_indices, summarize
from vinjector.sweep.study import Study, StudyError, load_study, make_study, parse_study_text

__all__ = ["run", "load_study", "make_study", "parse_study_text", "Study", "StudyError",
           "SweepResult", "summarize", "sobol_indices"]
