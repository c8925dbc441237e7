"""Parameter studies run through the real pipeline, starting with the seed paper's Figure 3.

- :mod:`~wavebench.study.plan`: the runs (:class:`RunSpec`, config hash, :func:`paper_plan`,
  :func:`parse_seeds`);
- :mod:`~wavebench.study.executors`: local process pool or Dask cluster;
- :mod:`~wavebench.study.targets`: embedded pipeline (data directory) or a server over HTTP;
- :mod:`~wavebench.study.manifest` and :mod:`~wavebench.study.sweep`: resumable execution;
- :mod:`~wavebench.study.table` (one row per run), :mod:`~wavebench.study.entries` (one row per
  configuration over seeds, with intervals), :mod:`~wavebench.study.figure`,
  :mod:`~wavebench.study.summary`: the outputs; :mod:`~wavebench.study.paper` ties them together.
"""

from wavebench.study.entries import build_entries
from wavebench.study.executors import DaskExecutor, LocalExecutor, make_executor
from wavebench.study.paper import StudyResult, run_paper_study
from wavebench.study.plan import ENGINES, RunSpec, paper_plan, parse_seeds, resolve_duration
from wavebench.study.sweep import SweepResult, run_sweep
from wavebench.study.targets import HttpTarget, PipelineTarget, make_target

__all__ = [
    "ENGINES",
    "DaskExecutor",
    "HttpTarget",
    "LocalExecutor",
    "PipelineTarget",
    "RunSpec",
    "StudyResult",
    "SweepResult",
    "build_entries",
    "make_executor",
    "make_target",
    "paper_plan",
    "parse_seeds",
    "resolve_duration",
    "run_paper_study",
    "run_sweep",
]
