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

from __future__ import annotations

import importlib
from typing import Any

#: Where each name of the package lives. Imported on first use (PEP 562), so that importing one
#: submodule (``simulate`` needs only :func:`parse_seeds`) does not import pandas, DuckDB and the
#: pipeline that the tables and entries need.
_LOCATIONS = {
    "build_entries": "entries",
    "DaskExecutor": "executors", "LocalExecutor": "executors", "make_executor": "executors",
    "StudyResult": "paper", "run_paper_study": "paper",
    "ENGINES": "plan", "RunSpec": "plan", "paper_plan": "plan", "parse_seeds": "plan", "resolve_duration": "plan",
    "SweepResult": "sweep", "run_sweep": "sweep",
    "HttpTarget": "targets", "PipelineTarget": "targets", "make_target": "targets",
}


def __getattr__(name: str) -> Any:
    if name not in _LOCATIONS:
        raise AttributeError(f"module 'wavebench.study' has no attribute {name!r}")
    return getattr(importlib.import_module(f"wavebench.study.{_LOCATIONS[name]}"), name)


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
