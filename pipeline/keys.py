"""The object key layout: Hive-style partitions that Athena (Glue) and the catalog rebuild read.

::

    raw/scenario=<id>/run=<run_id>/metadata.json               the submitter's RunMetadata
    raw/scenario=<id>/run=<run_id>/trajectory.<ext>            the upload, byte for byte
    status/run=<run_id>.json                                   processing state (mutable)
    baselines/scenario=<id>.json                               the scenario's baseline run
    results/<table>/scenario=<id>/run=<run_id>/energy=<v>/query=<v>/<table>.parquet

Each result table has its own prefix so that one Glue table covers it across all runs, with
scenario, run, energy and query versions as partition columns. Raw objects never change; all the
rest is recomputed from them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import PurePosixPath

RAW = "raw/"
RESULTS = "results/"
STATUS = "status/"
BASELINES = "baselines/"
METADATA_NAME = "metadata.json"
TRAJECTORY_STEM = "trajectory"

#: Written for every run besides the KPI tables: the run's KPI rows (one per distribution), the
#: KPI summary as JSON, and the per-sample trajectory with energy columns.
RUN_KPIS = "run_kpis"
SUMMARY = "summary"
#: The converted trajectory with its energy columns (``wavebench.pipeline.trajectories``).
TRAJECTORIES = "trajectories"

_SAFE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")
_RAW_KEY = re.compile(r"^raw/scenario=(?P<scenario>[^/]+)/run=(?P<run>[^/]+)/(?P<name>[^/]+)$")
_STATUS_KEY = re.compile(r"^status/run=(?P<run>[^/]+)\.json$")
_BASELINE_KEY = re.compile(r"^baselines/scenario=(?P<scenario>[^/]+)\.json$")


def is_key_segment(name: str) -> bool:
    """Whether ``name`` can be a result table (and so a key segment): letters, digits, ``_ . -``."""
    return bool(_SAFE.match(name)) and ".." not in name


def _check(kind: str, value: str) -> str:
    if not is_key_segment(value):
        raise ValueError(f"{kind} {value!r} cannot be part of an object key (use letters, digits, '_', '.', '-')")
    return value


def trajectory_suffix(filename: str) -> str:
    """The upload's extension(s), lower case (``run.CSV.gz`` → ``.csv.gz``), or ``.bin``."""
    suffixes = [s.lower() for s in PurePosixPath(filename).suffixes if re.fullmatch(r"\.[A-Za-z0-9]{1,10}", s)]
    return "".join(suffixes[-2:]) or ".bin"


@dataclass(frozen=True)
class RunKeys:
    """All keys of one run."""

    scenario_id: str
    run_id: str

    def __post_init__(self) -> None:
        _check("scenario id", self.scenario_id)
        _check("run id", self.run_id)

    @property
    def raw_prefix(self) -> str:
        return f"{RAW}scenario={self.scenario_id}/run={self.run_id}/"

    @property
    def metadata(self) -> str:
        return self.raw_prefix + METADATA_NAME

    def trajectory(self, filename: str) -> str:
        """Key of the raw trajectory, keeping the upload's extension so readers can tell its format."""
        return self.raw_prefix + TRAJECTORY_STEM + trajectory_suffix(filename)

    def result_prefix(self, table: str) -> str:
        """Prefix of all versions of one result table of this run."""
        return f"{RESULTS}{_check('table', table)}/scenario={self.scenario_id}/run={self.run_id}/"

    def result(self, table: str, energy_version: str, query_version: str, ext: str = "parquet") -> str:
        """Key of one result table made with these energy-model and query versions."""
        return (f"{self.result_prefix(table)}energy={_check('energy version', energy_version)}/"
                f"query={_check('query version', query_version)}/{table}.{ext}")


def status_key(run_id: str) -> str:
    return f"{STATUS}run={_check('run id', run_id)}.json"


def baseline_key(scenario_id: str) -> str:
    return f"{BASELINES}scenario={_check('scenario id', scenario_id)}.json"


def parse_raw_key(key: str) -> tuple[str, str, str] | None:
    """``(scenario_id, run_id, file name)`` of a raw object's key, or None for any other key."""
    m = _RAW_KEY.match(key)
    if not m or not (is_key_segment(m["scenario"]) and is_key_segment(m["run"])):
        return None
    return m["scenario"], m["run"], m["name"]


def parse_status_key(key: str) -> str | None:
    """The run id of a status object's key, or None."""
    m = _STATUS_KEY.match(key)
    return m["run"] if m else None


def parse_baseline_key(key: str) -> str | None:
    """The scenario id of a baseline object's key, or None."""
    m = _BASELINE_KEY.match(key)
    return m["scenario"] if m else None


def is_trajectory_name(name: str) -> bool:
    """Whether a raw object's file name is the trajectory (not the metadata)."""
    return name.startswith(TRAJECTORY_STEM + ".")
