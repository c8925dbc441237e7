"""An upload whose process died while storing it: kept (and queued) when it was stored whole,
undone when it was not, so nothing of it is listed half-way."""

from __future__ import annotations

from pathlib import Path

import pytest

from wavebench.pipeline import keys
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline


@pytest.fixture
def pipeline(local_settings):
    p = create_pipeline(local_settings.model_copy(update={"reproduce": False}))
    yield p
    p.close()


def killed_while_storing(pipeline, path: Path, run_id: str, *, stored_whole: bool) -> None:
    """What ``submit_spool`` leaves when its process dies: an entry nobody holds, and the
    objects written so far (no event sent for the trajectory: the kill came first)."""
    meta = RunMetadata(scenario_id="ring-22-v1", controller="idm", filename=path.name)
    layout = keys.RunKeys("ring-22-v1", run_id)
    entry = pipeline.pending.begin(run_id=run_id, scenario_id="ring-22-v1", metadata_key=layout.metadata,
                                   trajectory_key=layout.trajectory(path.name), step="metadata")
    pipeline.store.put_bytes(layout.metadata, meta.model_dump_json().encode())
    pipeline.deps.states.write_queued(run_id, meta)
    if stored_whole:
        entry.note(step="trajectory")
        target = pipeline.store.root / layout.trajectory(path.name)
        target.write_bytes(path.read_bytes())  # stored, and killed before its event was sent
    entry.release()  # the process is gone: so is its lock


def test_unfinished_uploads_are_undone_or_kept(pipeline, make_ring_csv) -> None:
    path = make_ring_csv("k.csv", duration_s=330.0)
    killed_while_storing(pipeline, path, "half", stored_whole=False)
    killed_while_storing(pipeline, path, "whole", stored_whole=True)
    pipeline.process_pending(60)  # only the metadata events: nothing can be processed yet
    assert {r.run_id: r.status for r in pipeline.list_runs()} == {"half": "queued", "whole": "queued"}
    assert pipeline.recover_uploads() == ["half"]
    assert [o.key for o in pipeline.store.list("") if "half" in o.key and not o.key.startswith("deleted/")] == []
    pipeline.process_pending(60)
    assert {r.run_id: r.status for r in pipeline.list_runs()} == {"whole": "done"}
    assert list(pipeline.pending.directory.iterdir()) == []
    assert pipeline.recover_uploads() == []


def test_an_entry_held_by_a_live_upload_is_left_alone(pipeline, make_ring_csv) -> None:
    entry = pipeline.pending.begin(run_id="live", scenario_id="ring-22-v1", metadata_key="m", trajectory_key="t",
                                   step="metadata")
    try:
        assert pipeline.recover_uploads() == []
        assert entry.path.exists()
    finally:
        entry.finish()
    assert list(pipeline.pending.directory.iterdir()) == []
