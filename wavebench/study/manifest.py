"""The study's manifest: which runs are simulated, submitted and processed, keyed by config hash.

It is what makes a study resumable. Every state change is written at once (to a temporary file
renamed over the old one, so an interrupted write never leaves a broken manifest), and a second
invocation skips what is recorded: a processed run is neither simulated nor resubmitted, a
submitted one is only waited for, a simulated one is only submitted.

A run's state is tied to the target it was submitted to (``target``): the same out directory
pointed at another server resubmits the kept trajectories there.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from wavebench.core.errors import InvalidInput, Problem
from wavebench.study.plan import RunSpec

State = Literal["simulated", "submitted", "done", "failed"]

#: Version of the manifest's layout.
MANIFEST_VERSION = 1

FILENAME = "manifest.json"


@dataclass
class Entry:
    """One run of the manifest.

    Attributes:
        spec: what was simulated.
        state: ``simulated`` (trajectory on disk) → ``submitted`` (run id known) → ``done`` | ``failed``.
        target: id of the pipeline the run was submitted to (None before submission).
        run_id: the pipeline's run id.
        sim: figures of the simulation (``wall_s`` [s], ``rows``, ``vehicles``, ``cavs``).
        summary: the pipeline's KPI summary once done.
        reasons: the pipeline's reasons when rejected or failed.
        is_baseline: whether the pipeline took it as the scenario's baseline.
    """

    spec: RunSpec
    state: State
    target: str | None = None
    run_id: str | None = None
    sim: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] | None = None
    reasons: list[dict[str, Any]] = field(default_factory=list)
    is_baseline: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {"spec": self.spec.to_dict(), "state": self.state, "target": self.target, "run_id": self.run_id,
                "sim": self.sim, "summary": self.summary, "reasons": self.reasons,
                "is_baseline": self.is_baseline}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Entry:
        return cls(spec=RunSpec.from_dict(data["spec"]), state=data["state"], target=data.get("target"),
                   run_id=data.get("run_id"), sim=data.get("sim") or {}, summary=data.get("summary"),
                   reasons=data.get("reasons") or [], is_baseline=bool(data.get("is_baseline")))


class Manifest:
    """The manifest file of one out directory; every change is saved immediately."""

    def __init__(self, path: Path, entries: dict[str, Entry] | None = None) -> None:
        self.path = path
        self.entries: dict[str, Entry] = entries or {}

    @classmethod
    def load(cls, out_dir: Path) -> Manifest:
        """The manifest of ``out_dir`` (empty when there is none yet).

        Raises:
            InvalidInput: the file exists but is not a manifest this version can read.
        """
        path = out_dir / FILENAME
        if not path.exists():
            return cls(path)
        try:
            data = json.loads(path.read_text())
            if data.get("version") != MANIFEST_VERSION:
                raise ValueError(f"version {data.get('version')!r}, expected {MANIFEST_VERSION}")
            entries = {key: Entry.from_dict(value) for key, value in data["runs"].items()}
        except (ValueError, KeyError, TypeError) as exc:
            raise InvalidInput(f"{path} is not a readable study manifest: {exc}",
                               [Problem(str(exc), file=str(path))]) from None
        for key, entry in entries.items():
            if entry.spec.key != key:
                raise InvalidInput(f"{path}: run {key} does not match its spec (hash {entry.spec.key})",
                                   [Problem("config hash mismatch", file=str(path), column=key)])
        return cls(path, entries)

    def get(self, key: str) -> Entry | None:
        return self.entries.get(key)

    def put(self, entry: Entry) -> None:
        """Record ``entry`` under its config hash and save the manifest."""
        self.entries[entry.spec.key] = entry
        self.save()

    def save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        data = {"version": MANIFEST_VERSION,
                "runs": {key: e.to_dict() for key, e in sorted(self.entries.items())}}
        fd, tmp = tempfile.mkstemp(prefix=".manifest.", suffix=".tmp", dir=self.path.parent)
        try:
            with os.fdopen(fd, "w") as fh:
                json.dump(data, fh, indent=2, default=str)
            os.replace(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
