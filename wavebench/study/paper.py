"""The seed paper's controller study end to end: sweep, run table, entries, figure, summary.

``wavebench study paper`` is a thin shell around :func:`run_paper_study`; see ``docs/study.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from wavebench.study.entries import build_entries
from wavebench.study.executors import Executor
from wavebench.study.figure import write_html, write_png
from wavebench.study.plan import RunSpec
from wavebench.study.summary import write_summary
from wavebench.study.sweep import DEFAULT_TIMEOUT_S, Reporter, SweepResult, run_sweep
from wavebench.study.table import build_table
from wavebench.study.targets import Target

#: Output file names inside ``--out``.
OUTPUTS = {"png": "figure.png", "html": "figure.html", "csv": "table.csv", "entries": "entries.csv",
           "summary": "summary.md"}


@dataclass
class StudyResult:
    """What a study produced.

    Attributes:
        sweep: what the sweep did (counts, failures, wall time).
        table: one row per processed run (``table.csv``).
        entries: one row per configuration over its seeds, with intervals (``entries.csv``), the
            figure's points.
        files: output kind (``png``, ``html``, ``csv``, ``entries``, ``summary``, ``manifest``) -> path.
    """

    sweep: SweepResult
    table: pd.DataFrame
    entries: pd.DataFrame = field(default_factory=pd.DataFrame)
    files: dict[str, Path] = field(default_factory=dict)


def write_outputs(table: pd.DataFrame, entries: pd.DataFrame, out_dir: Path, scenario_id: str,
                  failed=()) -> dict[str, Path]:
    """Write the figure (PNG, HTML), the run and entries CSVs and the summary into ``out_dir``."""
    files = {kind: out_dir / name for kind, name in OUTPUTS.items()}
    table.to_csv(files["csv"], index=False)
    entries.to_csv(files["entries"], index=False)
    write_png(entries, files["png"], scenario_id)
    write_html(entries, files["html"], scenario_id)
    write_summary(table, entries, files["summary"], scenario_id, failed)
    return files


def run_paper_study(specs: Sequence[RunSpec], *, executor: Executor, target: Target, out_dir: Path,
                    reporter: Reporter | None = None, timeout_s: float = DEFAULT_TIMEOUT_S,
                    keep_trajectories: bool = False) -> StudyResult:
    """Run the sweep ``specs`` (one scenario and engine, a baseline per seed) and write every output.

    Args:
        specs: from :func:`wavebench.study.plan.paper_plan`.
        executor: where the simulations run (:func:`wavebench.study.executors.make_executor`).
        target: where runs are submitted (:func:`wavebench.study.targets.make_target`).
        out_dir: outputs and the manifest that makes the study resumable.
        reporter: progress; silent when None.
        timeout_s: [s] longest wait for one run's processing.
        keep_trajectories: keep trajectory files after processing.

    Returns:
        The sweep's counts, the run and entries tables and the output files. Runs that failed are listed in
        ``result.sweep.failed`` and in the summary; the outputs cover the rest.
    """
    scenarios = {s.scenario_id for s in specs}
    if len(scenarios) != 1:
        raise ValueError(f"a study covers one scenario, got {sorted(scenarios)}")
    engines = {s.engine for s in specs}
    if len(engines) != 1:
        raise ValueError(f"a study covers one engine, got {sorted(engines)}")
    scenario_id = scenarios.pop()
    out_dir = Path(out_dir)
    sweep = run_sweep(specs, executor=executor, target=target, out_dir=out_dir, reporter=reporter,
                      timeout_s=timeout_s, keep_trajectories=keep_trajectories)
    table = build_table(sweep.done)
    entries = build_entries(table)
    files = write_outputs(table, entries, out_dir, scenario_id, sweep.failed)
    files["manifest"] = out_dir / "manifest.json"
    return StudyResult(sweep=sweep, table=table, entries=entries, files=files)
