"""Where a study submits its runs: an embedded pipeline in a data directory, or a server over HTTP.

Both go through the real pipeline (stored raw upload → queue → handler → KPIs); the study only
ever sees what any other submitter sees: a run id, then a status and the KPI summary.

The study's baseline is submitted as the scenario's baseline only when the scenario has none
yet, because the leaderboard keeps the first one and a baseline changes every other run's
improvement. The study's own comparisons always use its own baseline (same seed and horizon),
whatever the target's is.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from wavebench import __version__
from wavebench.client import FINAL, ApiError, Client
from wavebench.core.errors import Conflict, InvalidInput, NotFound, WavebenchError
from wavebench.pipeline.consumers import ConsumerProcesses
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.settings import load_settings
from wavebench.study.plan import BASELINE_CONTROLLER, RunSpec
from wavebench.web.paths import API_PREFIX


class TargetError(WavebenchError):
    """The target refused or lost a run; the message says which and why."""

    status, code = 502, "target_error"


class RunRefused(TargetError):
    """The target refused one run (e.g. a seed its entry already has, or metadata the file
    contradicts); the study records it as failed and goes on with the others."""

    status, code = 409, "run_refused"


#: HTTP statuses of an upload that refuse that one run, not the study.
REFUSED_STATUSES = frozenset({400, 409, 413, 422})


@dataclass(frozen=True)
class Outcome:
    """A processed run as the pipeline reports it.

    Attributes:
        status: ``done``, ``rejected`` or ``failed``.
        summary: the KPI summary when done.
        reasons: problems as dicts ``{message, file, row, column}`` otherwise.
    """

    status: str
    summary: dict[str, Any] | None = None
    reasons: list[dict[str, Any]] = field(default_factory=list)


class Target(Protocol):
    """A pipeline to submit runs to."""

    id: str

    def has_baseline(self, scenario_id: str) -> bool: ...

    def submit(self, path: Path, spec: RunSpec, is_baseline: bool) -> tuple[str, bool]: ...

    def wait(self, run_id: str, timeout_s: float) -> Outcome: ...

    def fetch(self, run_id: str) -> Outcome | None: ...

    def close(self) -> None: ...


def metadata_fields(spec: RunSpec, is_baseline: bool) -> dict[str, Any]:
    """The run's metadata as the pipeline's :class:`~wavebench.pipeline.service.RunMetadata` fields.

    A SUMO run declares no engine version: its trajectory's ``wavebench.run`` record carries
    SUMO's own (``SUMO 1.28.0``), which the pipeline takes, and declaring ours would contradict it.
    """

    return {
        "scenario_id": spec.scenario_id,
        "controller": spec.controller or BASELINE_CONTROLLER,
        "params": spec.param_dict,
        "penetration": spec.penetration,
        "engine": spec.engine,
        "engine_version": __version__ if spec.engine == "numpy" else "",
        "seed": spec.seed,
        "is_baseline": is_baseline,
        "notes": f"wavebench study paper, run {spec.key}, {spec.duration:g} s simulated on {spec.engine}",
    }


#: The consumers' log (a line per run) in the data directory, off the study's own output.
CONSUMER_LOG = "consumers.log"


class PipelineTarget:
    """The embedded pipeline of a data directory; its consumers run beside this process while
    needed: ``server_consumers`` processes (:class:`wavebench.pipeline.consumers.ConsumerProcesses`),
    so that runs are processed side by side and never hold the study's own interpreter.

    The study's own runs are not re-simulated to check their provenance (``reproduce`` off for
    its consumers): they were simulated by this very code from the provenance a re-simulation
    would use, so the check would repeat the simulation and find the same numbers.

    Args:
        data_dir: the pipeline's data directory (created if missing); None for the settings'
            default (``WAVEBENCH_DATA_DIR``).
    """

    def __init__(self, data_dir: Path | None = None) -> None:

        settings = load_settings(data_dir=data_dir).model_copy(update={"reproduce": False})
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        self.id = f"data:{settings.data_dir.resolve()}"
        self.pipeline = create_pipeline(settings)
        self.consumers = ConsumerProcesses(settings.data_dir, settings.server_consumers,
                                           {"WAVEBENCH_REPRODUCE": "false"},
                                           log=settings.data_dir / CONSUMER_LOG)

    def has_baseline(self, scenario_id: str) -> bool:
        return self.pipeline.baseline(scenario_id) is not None

    def submit(self, path: Path, spec: RunSpec, is_baseline: bool) -> tuple[str, bool]:
        """Submit a trajectory; returns ``(run_id, is_baseline)``."""

        metadata = RunMetadata(**metadata_fields(spec, is_baseline), submitter="wavebench-study",
                               filename=path.name)
        try:
            with path.open("rb") as fh:
                record = self.pipeline.submit(fh, metadata)
        except (Conflict, InvalidInput) as exc:
            raise RunRefused(exc.message) from None
        # Started on the first submission: a resumed study with nothing to do needs no consumer.
        self.consumers.start()
        return record.run_id, is_baseline

    def wait(self, run_id: str, timeout_s: float) -> Outcome:
        self.consumers.start()
        record = self.pipeline.wait_until_processed(run_id, timeout_s)
        return Outcome(record.status, record.summary, list(record.reasons))

    def fetch(self, run_id: str) -> Outcome | None:
        """The run's current status and summary, or None when the pipeline has no such run."""

        try:
            record = self.pipeline.get_run(run_id)
        except NotFound:
            return None
        return Outcome(record.status, record.summary, list(record.reasons))

    def close(self) -> None:
        self.consumers.stop()
        self.pipeline.close()


class HttpTarget:
    """A wavebench server: uploads to ``POST /api/v1/runs`` with a bearer token, status from ``GET``.

    Args:
        url: the server's base URL, e.g. ``http://127.0.0.1:8000``.
        token: an API token (``wavebench token create``); an admin token lets the study's
            baseline become the scenario's baseline on a fresh server.
        poll_s: [s] interval of the status polls (the API has no push channel).
        timeout_s: [s] timeout of one HTTP request.
    """

    def __init__(self, url: str, token: str, poll_s: float = 0.25, timeout_s: float = 600.0) -> None:

        try:
            self._client = Client(url, token, timeout_s)
        except ValueError as exc:
            raise ValueError(f"--url: {exc}") from None
        self.url = self._client.url
        self.id = f"url:{self.url}"
        self.poll_s = poll_s

    def _call(self, what: str, fn, *args):

        try:
            return fn(*args)
        except ApiError as exc:
            raise TargetError(f"{what}: {exc}") from None

    def has_baseline(self, scenario_id: str) -> bool:
        scenarios = self._call("listing scenarios", self._client.get, f"{API_PREFIX}/scenarios")
        return any(s["id"] == scenario_id and s.get("baseline") for s in scenarios)

    def submit(self, path: Path, spec: RunSpec, is_baseline: bool) -> tuple[str, bool]:
        """Upload a trajectory as the request body; returns ``(run_id, is_baseline)``.

        A baseline refused for lack of an admin token (403) is submitted again as a plain run.
        """

        fields = metadata_fields(spec, is_baseline)
        query: list[tuple[str, str]] = [
            ("scenario_id", fields["scenario_id"]), ("controller", fields["controller"]),
            ("penetration", repr(fields["penetration"])), ("engine", fields["engine"]),
            ("seed", str(fields["seed"])), ("notes", fields["notes"]), ("filename", path.name),
        ]
        if fields["engine_version"]:
            query.append(("engine_version", fields["engine_version"]))
        query += [("param", f"{k}={v!r}") for k, v in fields["params"].items()]
        if is_baseline:
            query.append(("is_baseline", "true"))
        try:
            accepted = self._client.upload(path, query)
        except ApiError as exc:
            if exc.status == 403 and is_baseline:
                return self.submit(path, spec, False)
            if exc.status in REFUSED_STATUSES:
                raise RunRefused(f"uploading {path.name}: {exc}") from None
            raise TargetError(f"uploading {path.name}: {exc}") from None
        return accepted["run_id"], is_baseline

    def wait(self, run_id: str, timeout_s: float) -> Outcome:
        run = self._call(f"reading run {run_id}", self._client.wait, run_id, timeout_s, self.poll_s)
        if run["status"] not in FINAL:
            raise TimeoutError(f"run {run_id} still {run['status']} after {timeout_s} s")
        return Outcome(run["status"], run.get("summary"), list(run.get("reasons") or []))

    def fetch(self, run_id: str) -> Outcome | None:
        """The run's current status and summary, or None when the server has no such run."""
        run = self._call(f"reading run {run_id}", self._client.run, run_id)
        if run is None:
            return None
        return Outcome(run["status"], run.get("summary"), list(run.get("reasons") or []))

    def close(self) -> None:
        self._client.close()


def make_target(data_dir: Path | None = None, url: str | None = None, token: str | None = None) -> Target:
    """An :class:`HttpTarget` for ``url`` + ``token``, else a :class:`PipelineTarget` for ``data_dir``.

    Raises:
        ValueError: both given, or a URL without a token.
    """
    if url and data_dir:
        raise ValueError("give either --data DIR or --url URL --token T, not both")
    if url:
        if not token:
            raise ValueError("--url needs --token (create one with `wavebench token create`)")
        return HttpTarget(url, token)
    if token:
        raise ValueError("--token needs --url")
    return PipelineTarget(data_dir)
